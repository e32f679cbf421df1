"""A PPO-trained target in scenario files, the oracle, ``aseq eval`` and ``aseq adversary target|train --learner ppo``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents import learned_target_ppo as P
from agents.aseq import load_checkpoint
from agents.learned_target import LearnedTargetConfig
from agents.oracle import OraclePolicy, plan_crossing
from agents.registry import check_scenarios, make_target
from aseq_marl import adversary as A
from aseq_marl.cli import main
from aseq_marl.episode import run_episode
from aseq_marl.experiments import make_policy
from envs import observation as O
from envs import scenarios as S
from envs.intersection import IntersectionEnv

ACC = tuple(float(a) for a in range(-6, 4))


def _network(seed: int) -> dict:
    """A random network in make_net's layout whose greedy play varies with the state."""
    rng = np.random.default_rng(seed)
    space = IntersectionEnv().observation_space("target")
    out = {"centre": ((space.low + space.high) / 2).astype(np.float32),
           "half_width": np.maximum((space.high - space.low) / 2, 1e-6).astype(np.float32)}
    width = O.SIZE
    for k, h in enumerate((16, len(ACC))):
        out[f"mlp.{2 * k}.weight"] = rng.normal(0, 0.8, (h, width)).astype(np.float32)
        out[f"mlp.{2 * k}.bias"] = rng.normal(0, 0.8, h).astype(np.float32)
        width = h
    return out


def _suite_file(folder: Path, checkpoint: str, n: int = 6) -> Path:
    return A.write_suite(folder / "suite.toml", A.with_learned(S.random_suite(n, 77), checkpoint))


def test_ppo_target_from_a_scenario_file_is_played_and_the_oracle_plans_against_it(tmp_path):
    P.save_ppo_target(tmp_path / "t", _network(3), P.PPOTargetConfig(), ACC, 0.1)
    suite = S.load_scenarios(_suite_file(tmp_path, "t/checkpoint.npz"))
    check_scenarios(suite)
    env = IntersectionEnv(scenarios=suite)
    crossed = 0
    distinct = set()
    for sc in suite:
        pol = make_target(sc.target, env.accelerations("target"))
        assert isinstance(pol, P.PPOTarget)
        # the runner builds the same policy from the file and plays it at every step
        log = run_episode(env, {"ego": make_policy("yielding", env)}, scenario=sc.name)
        env.reset(options={"scenario": sc.name})
        assert log.actions["target"][0] == pol.act(env.observe("target", env.vehicles))
        given = run_episode(env, {"ego": make_policy("yielding", env), "target": pol}, scenario=sc.name)
        assert log.actions["target"].tolist() == given.actions["target"].tolist()
        distinct |= set(log.actions["target"][log.actions["target"] >= 0].tolist())
        # the oracle without a target policy plans against the PPO policy ...
        env.reset(options={"scenario": sc.name})
        p_auto = plan_crossing(env)
        env.reset(options={"scenario": sc.name})
        p_given = plan_crossing(env, target_policy=pol)
        assert p_auto.actions == p_given.actions and p_auto.crossing_time_s == p_given.crossing_time_s
        # ... and its plan, replayed in the env with the PPO target driving, is collision-free
        olog = run_episode(env, {"ego": OraclePolicy(env)}, scenario=sc.name)
        if p_auto.crossing_time_s is not None:
            crossed += 1
            assert not olog.collided
            assert olog.cleared_time_s["ego"] == pytest.approx(p_auto.crossing_time_s)
    assert crossed >= len(suite) // 2
    assert len(distinct) > 1  # not a constant target


def test_aseq_eval_plays_a_scenario_file_naming_a_ppo_target(tmp_path):
    P.save_ppo_target(tmp_path / "t", _network(5), P.PPOTargetConfig(), ACC, 0.1)
    f = _suite_file(tmp_path, "t/checkpoint.npz", n=4)
    out = tmp_path / "eval.json"
    rec = tmp_path / "rec"
    assert main(["eval", "--policy", "constant", "--scenarios", str(f), "--out", str(out), "--record", str(rec),
                 "--quiet"]) == 0
    data = json.loads(out.read_text())
    assert data["summary"]["episodes"] == 4
    assert any(rec.iterdir())  # the recordings were written, with the PPO target driving
    # the episodes eval reports are the PPO target's: the same outcomes as run_episode with it
    suite = S.load_scenarios(f)
    env = IntersectionEnv(scenarios=suite)
    coll = [run_episode(env, {"ego": make_policy("constant", env)}, scenario=sc.name).collided for sc in suite]
    assert data["summary"]["collision_rate"] == pytest.approx(sum(coll) / len(coll))


def test_a_damaged_ppo_checkpoint_in_a_scenario_file_is_one_line(tmp_path, capsys):
    ck = P.save_ppo_target(tmp_path / "t", _network(5), P.PPOTargetConfig(), ACC, 0.1)
    f = _suite_file(tmp_path, "t/checkpoint.npz", n=2)
    ck.write_bytes(ck.read_bytes()[:-40])
    assert main(["eval", "--policy", "constant", "--scenarios", str(f), "--out", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "checkpoint.npz" in err


def test_adversary_target_cli_trains_a_ppo_target_and_reports_the_egos_collisions(tmp_path, capsys):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"target_scenarios": 20, "ppo_target": {"ppo": {"base": {"frames_per_batch": 500}}}}))
    out = tmp_path / "duel"
    assert main(["adversary", "target", "--out", str(out), "--ego", "constant", "--learner", "ppo", "--target-frames",
                 "1000", "--eval-scenarios", "4", "--config", str(cfg), "--quiet"]) == 0
    printed = json.loads(capsys.readouterr().out)
    report = json.loads((out / "report.json").read_text())
    assert report["learner"] == "ppo" and report["target"]["learner"] == "ppo"
    assert printed["against_target"]["episodes"] == report["against_target"]["episodes"] == 4
    _, meta = load_checkpoint(out / "target" / "checkpoint.npz")
    assert meta["role"] == P.ROLE and meta["frames"] == 1000 and meta["trained_against"] == "constant"
    assert P.PPOTargetConfig.from_dict(meta["target_config"]).target.objective == "adversarial"
    # the suite it wrote names the checkpoint and evaluates
    assert main(["eval", "--policy", "constant", "--scenarios", str(out / "target" / "scenarios.toml"), "--out",
                 str(tmp_path / "e.json"), "--no-oracle", "--quiet"]) == 0


def test_learner_config_is_validated_and_the_default_stays_tabular(tmp_path, capsys):
    assert A.AdversaryConfig().learner == "tabular"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"learner": "sarsa"}))
    assert main(["adversary", "target", "--out", str(tmp_path / "o"), "--ego", "constant", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "learner" in err and len(err.strip().splitlines()) == 1
    bad.write_text(json.dumps({"ppo_target": {"ppo": {"base": {"backend": "batched"}}}}))
    assert main(["adversary", "target", "--out", str(tmp_path / "o"), "--ego", "constant", "--config", str(bad)]) == 2
    assert "backend" in capsys.readouterr().err


def test_ppo_adversarial_training_judges_collisions_with_the_oracle():
    """The PPO trainer's adversarial reward is the honest one: each collision of the training
    episodes carries the avoidability verdict of the oracle on the realised trajectory."""
    cfg = P.PPOTargetConfig(target=LearnedTargetConfig(objective="adversarial"))
    cfg = cfg.replace(ppo=cfg.ppo.replace(base=cfg.ppo.base.replace(frames=1500, frames_per_batch=500)))
    suite = A.target_training_suite(20, 0, 1)
    res = A.train_target_ppo(cfg, "constant", suite, seed=0)
    assert res.frames == 1500
    judged = [c for c in res.curve if c["collided"]]
    assert judged and all(c["avoidable"] is not None for c in judged)
    # and the episode's return is the objective's terminal reward of that verdict
    for c in res.curve:
        expected = {True: 1.0, False: -1.0}
        if c["collided"]:
            assert c["return"] == pytest.approx(expected[c["avoidable"]])
        elif c["min_distance_m"] >= cfg.target.near_miss_m:
            assert c["return"] == 0.0


@pytest.mark.slow
def test_adversary_train_with_the_ppo_learner(tmp_path):
    out = tmp_path / "adv"
    assert main(["adversary", "train", "--out", str(out), "--generations", "1", "--ego-episodes", "200",
                 "--learner", "ppo", "--target-frames", "2000", "--eval-scenarios", "5", "--workers", "1",
                 "--quiet"]) == 0
    _, meta = load_checkpoint(out / "generation_1" / "target" / "checkpoint.npz")
    assert meta["role"] == P.ROLE
    report = json.loads((out / "report.json").read_text())
    assert report["targets"][0]["learner"] == "ppo"
