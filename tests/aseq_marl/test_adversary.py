"""Learned targets in scenario files, the honest adversarial objective, and iterated best response."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agents.aseq import Discretiser
from agents.learned_target import LearnedTarget, LearnedTargetConfig, ReplayTarget, save_target
from agents.oracle import OraclePolicy, plan_crossing
from agents.registry import check_scenarios, make_target
from aseq_marl import adversary as A
from aseq_marl.episode import run_episode
from aseq_marl.experiments import make_policy
from envs import scenarios as S
from envs.intersection import IntersectionEnv
from envs.scenarios import ScenarioError

ACC = tuple(float(a) for a in range(-6, 4))


def _write_target(folder: Path, seed: int = 0, cfg: LearnedTargetConfig | None = None) -> Path:
    cfg = cfg or LearnedTargetConfig()
    d = Discretiser(cfg.discretisation, 0, len(ACC))
    q = np.random.default_rng(seed).normal(size=(d.n_states, len(ACC)))
    return save_target(folder, q, cfg, ACC, 0.1)


def _suite_file(folder: Path, checkpoint: str, n: int = 12) -> Path:
    ics = S.random_suite(n, 77)
    return A.write_suite(folder / "suite.toml", A.with_learned(ics, checkpoint))


def test_scenario_file_resolves_a_relative_checkpoint_against_its_folder(tmp_path):
    _write_target(tmp_path / "targets" / "t1")
    f = _suite_file(tmp_path / "suites", "../targets/t1")
    text = f.read_text()
    assert 'checkpoint = "../targets/t1"' in text and 'behavior = "learned"' in text
    suite = S.load_scenarios(f)
    assert {sc.target.params["checkpoint"] for sc in suite} == {str(tmp_path.resolve() / "suites" / "../targets/t1")}
    check_scenarios(suite)
    assert isinstance(make_target(suite[0].target, ACC), LearnedTarget)
    # written back and read again: the same scenarios
    assert S.parse_scenarios(__import__("tomllib").loads(S.dump_scenarios(suite))) == suite


def test_learned_target_from_a_scenario_file_is_played_and_the_oracle_plans_against_it(tmp_path):
    _write_target(tmp_path / "t", seed=4)
    suite = S.load_scenarios(_suite_file(tmp_path, "t/checkpoint.npz", n=4))
    env = IntersectionEnv(scenarios=suite)
    played = 0
    for sc in suite:
        pol = make_target(sc.target, env.accelerations("target"))
        log = run_episode(env, {"ego": make_policy("constant", env)}, scenario=sc.name)
        # the target the runner built from the file played the checkpoint's greedy policy
        env.reset(options={"scenario": sc.name})
        obs = env.observe("target", env.vehicles)
        assert log.actions["target"][0] == pol.act(obs)
        played += 1
        # the oracle without a target policy plans against the same learned policy ...
        env.reset(options={"scenario": sc.name})
        p_auto = plan_crossing(env)
        env.reset(options={"scenario": sc.name})
        p_given = plan_crossing(env, target_policy=pol)
        assert p_auto.actions == p_given.actions and p_auto.crossing_time_s == p_given.crossing_time_s
        # ... and where a collision-free crossing exists, playing it is collision-free in the env
        olog = run_episode(env, {"ego": OraclePolicy(env)}, scenario=sc.name)
        if p_auto.crossing_time_s is not None:
            assert not olog.collided
            assert olog.cleared_time_s["ego"] == pytest.approx(p_auto.crossing_time_s)
    assert played == len(suite)


@pytest.mark.parametrize("problem", ["missing", "corrupt", "ego_table", "params_and_field", "not_a_string"])
def test_bad_checkpoints_are_rejected_with_one_line_naming_the_file(tmp_path, problem):
    f = tmp_path / "s.toml"
    target = 'distance_to_conflict_m = 40.0, speed_mps = 12.0, behavior = "learned"'
    if problem == "missing":
        target += ', checkpoint = "nowhere.npz"'
    elif problem == "corrupt":
        (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04garbage")
        target += ', checkpoint = "bad.npz"'
    elif problem == "ego_table":
        from agents.aseq import save_checkpoint
        save_checkpoint(tmp_path / "ego.npz", np.zeros((3, 10)), {"config": {}})
        target += ', checkpoint = "ego.npz"'
    elif problem == "params_and_field":
        target += ', checkpoint = "a.npz", params = { checkpoint = "b.npz" }'
    else:
        target += ", checkpoint = 3"
    f.write_text(f'[[scenario]]\nname = "x"\nego = {{ distance_to_conflict_m = 40.0, speed_mps = 10.0 }}\n'
                 f'target = {{ {target} }}\n')
    with pytest.raises(ScenarioError) as e:
        check_scenarios(S.load_scenarios(f))
    msg = str(e.value)
    assert "\n" not in msg
    if problem in ("missing", "corrupt", "ego_table"):
        assert str(tmp_path) in msg
    else:
        assert "target.checkpoint" in msg
    from aseq_marl.cli import main
    assert main(["eval", "--policy", "constant", "--scenarios", str(f), "--out", str(tmp_path / "o.json")]) == 2


def test_a_learned_target_without_checkpoint_is_rejected():
    sc = S.Scenario("x", S.EgoInit(40.0, 10.0), S.TargetInit(40.0, 12.0, behavior="learned"))
    with pytest.raises(ScenarioError, match="needs 'checkpoint"):
        check_scenarios([sc])


def test_adversarial_reward_counts_only_avoidable_failures():
    cfg = LearnedTargetConfig()
    calls = []

    def judge(answer):
        return lambda: calls.append(1) or answer

    assert A.adversarial_reward(cfg, False, 10.0, judge(True)) == 0.0 and not calls  # far apart: not judged
    assert A.adversarial_reward(cfg, True, 0.0, judge(True)) == cfg.collision_reward
    assert A.adversarial_reward(cfg, True, 0.0, judge(False)) == -cfg.unavoidable_penalty
    assert A.adversarial_reward(cfg, False, 2.0, judge(True)) == pytest.approx(cfg.near_miss_reward * 0.5)
    assert A.adversarial_reward(cfg, False, 2.0, judge(False)) == 0.0


def test_avoidable_uses_the_oracle_on_the_realised_trajectory():
    # the target stands on the conflict point (malicious holds its initial speed, 0): no ego can cross
    blocked = S.Scenario("blocked", S.EgoInit(40.0, 10.0), S.TargetInit(0.0, 0.0, behavior="malicious"))
    free = S.Scenario("free", S.EgoInit(40.0, 10.0), S.TargetInit(45.0, 12.0, behavior="malicious"))
    env = IntersectionEnv(scenarios=[blocked, free])
    verdict = {}
    for sc in (blocked, free):
        log = run_episode(env, {"ego": make_policy("constant", env)}, scenario=sc.name)
        replay = A.replay_from_log(env, log)
        verdict[sc.name] = (log.collided, A.avoidable(env, sc, replay))
    assert verdict["blocked"][1] is False
    assert verdict["free"] == (True, True)  # the constant-speed ego is hit; the oracle would not have been


def test_replay_of_a_realised_trajectory_gives_the_oracle_the_same_plan():
    suite = S.random_suite(6, 5)
    env = IntersectionEnv(scenarios=suite)
    for sc in suite:
        log = run_episode(env, {"ego": make_policy("constant", env)}, scenario=sc.name)
        replay = A.replay_from_log(env, log)
        env.reset(options={"scenario": sc.name})
        direct = plan_crossing(env)  # malicious ignores the ego: its replay is the same target
        env.reset(options={"scenario": sc.name})
        assert plan_crossing(env, target_policy=replay).actions == direct.actions
        assert isinstance(replay, ReplayTarget) and not replay.ambiguous


@pytest.mark.slow  # about 30 s alone (300 training episodes, each collision judged by the oracle)
def test_best_response_target_beats_the_scripted_malicious_one_for_a_fixed_ego(tmp_path):
    """Small budget: a target trained (one best-response step of the iteration) against a fixed
    ego makes it fail avoidably more often than the scripted malicious target on the same
    initial conditions. The fixed ego is the scripted 'constant' one (a trained ASEQ ego takes
    minutes; the real run against it is in the README). What was found: the scripted
    'yielding' ego re-plans every step and was never hit by any target, learned or scripted
    (0/30 each, 600 training episodes), so it cannot show a difference. 300 training episodes
    were enough while the judge (the oracle) planned for the paper's instant actuator; with the
    jerk-limited ego's oracle, which finds more crossings and so counts more of the scripted
    target's collisions as avoidable, 300 gave 0.37 against 0.30 and 600 give 0.70."""
    base = LearnedTargetConfig()
    cfg = replace(base, qlearning=replace(base.qlearning, episodes=600, epsilon_decay_fraction=0.7))
    res = A.train_target(cfg, "constant", S.random_suite(40, 3, prefix="adv"), seed=0)
    save_target(tmp_path / "t", res.q, cfg, ACC, 0.1)
    ics = S.random_suite(30, 11)
    learned = A.write_suite(tmp_path / "t" / "s.toml", A.with_learned(ics, "checkpoint.npz"))
    scripted = A.write_suite(tmp_path / "m.toml", ics)
    rate = {}
    for name, suite in (("learned", learned), ("malicious", scripted)):
        ev = A.evaluate_ego("constant", suite)
        rate[name] = sum(bool(r["avoidable"]) for r in ev["rows"] if r["collided"]) / len(ev["rows"])
    print("avoidable collision rate of the constant-speed ego:", rate)
    assert rate["learned"] >= rate["malicious"] + 0.15, rate


@pytest.mark.slow
def test_adversary_train_cli_writes_generations_and_a_report(tmp_path):
    from aseq_marl.cli import main
    out = tmp_path / "adv"
    assert main(["adversary", "train", "--out", str(out), "--generations", "1", "--ego-episodes", "200",
                 "--target-episodes", "40", "--eval-scenarios", "4", "--workers", "1", "--quiet"]) == 0
    assert (out / "generation_1" / "target" / "checkpoint.npz").is_file()
    assert (out / "generation_1" / "ego" / "checkpoint.npz").is_file()
    report = json.loads((out / "report.json").read_text())
    assert set(report["results"]) == {"generation_0/ego", "generation_1/ego"}
    assert {"generation_1", "pool", "scripted_malicious"} <= set(report["results"]["generation_1/ego"])
    assert "avoidable collisions" in (out / "report.md").read_text()
    # the target is usable in a scenario file, the ego by aseq eval --policy
    check_scenarios(S.load_scenarios(out / "generation_1" / "target" / "scenarios.toml"))
    assert main(["eval", "--policy", str(out / "generation_1" / "ego"), "--scenarios",
                 str(out / "generation_1" / "target" / "scenarios.toml"), "--out", str(tmp_path / "e.json"),
                 "--no-oracle", "--quiet"]) == 0


def test_payoff_objective_learns_from_the_targets_altered_payoff(tmp_path):
    base = LearnedTargetConfig(objective="payoff")
    cfg = replace(base, qlearning=replace(base.qlearning, episodes=15))
    suite = S.random_suite(5, 8, prefix="pay")
    res = A.train_target(cfg, "yielding", suite, seed=1)
    assert len(res.curve) == 15 and np.abs(res.q).sum() > 0
    # the return is the sum of the env's target payoff U over the target's steps (+ the collision term)
    env = IntersectionEnv(scenarios=suite)
    first = res.curve[0]
    assert all(c["avoidable"] is None for c in res.curve)  # the payoff objective never asks the oracle
    assert np.isfinite(first["return"]) and first["return"] > 0  # U > 0 while it drives (f_e = v / v_max)
    path = save_target(tmp_path / "p", res.q, cfg, env.accelerations("target"), 0.1)
    assert make_target(S.TargetInit(40.0, 12.0, behavior="learned", params={"checkpoint": str(path)}),
                       env.accelerations("target")).cfg.objective == "payoff"


def test_adversary_cli_rejects_bad_config_in_one_line(tmp_path, capsys):
    from aseq_marl.cli import main
    bad = tmp_path / "c.json"
    bad.write_text('{"generations": 0}')
    assert main(["adversary", "train", "--out", str(tmp_path / "o"), "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "generations" in err and "\n" not in err
    bad.write_text("{not json")
    assert main(["adversary", "train", "--out", str(tmp_path / "o"), "--config", str(bad)]) == 2
    assert not (tmp_path / "o").exists()
