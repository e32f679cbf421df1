"""Shared baseline parts: the ego env, the driving reward, make_env, checkpoints, eval dispatch, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from agents.baselines import common
from agents.baselines.common import BaselineCheckpointError, BaselineConfig, DrivingRewardConfig, EgoEnv, driving_reward
from agents.registry import make_target_policy
from aseq_marl.model.config import ConfigError
from envs.intersection import IntersectionEnv


def test_driving_reward_parts_are_named_and_summed():
    cfg = DrivingRewardConfig()
    p = driving_reward(cfg, ds_m=1.2, da_mps2=-3.0, collided=False, timed_out=False, cleared=False)
    assert p["r_progress"] == pytest.approx(cfg.progress_per_m * 1.2)
    assert p["r_comfort"] == pytest.approx(-cfg.comfort_per_mps2 * 3.0)
    assert p["r_collision"] == p["r_timeout"] == p["r_cleared"] == 0.0
    assert p["reward"] == pytest.approx(p["r_progress"] + p["r_comfort"])
    hit = driving_reward(cfg, 0.0, 0.0, collided=True, timed_out=False, cleared=False)
    assert hit["reward"] == cfg.collision
    with pytest.raises(ConfigError, match="DrivingRewardConfig.collision"):
        DrivingRewardConfig(collision=5.0)


def test_ego_env_plays_the_scripted_target_like_the_raw_env(small_suite):
    """The single-agent view gives the raw env's ego transitions when the target is
    driven by its scenario's scripted behaviour."""
    ego = EgoEnv(small_suite)
    raw = IntersectionEnv(scenarios=small_suite)
    rng = np.random.default_rng(1)
    for sc in small_suite:
        o1, _ = ego.reset(seed=3, options={"scenario": sc.name})
        obs, _ = raw.reset(seed=3, options={"scenario": sc.name})
        tpol = make_target_policy(sc.target.behavior, raw.accelerations("target"), **sc.target.params)
        tpol.reset(sc.seed)
        np.testing.assert_array_equal(o1, obs["ego"])
        done = False
        while not done:
            a = int(rng.integers(10))
            acts = {"ego": a}
            if "target" in raw.agents:
                acts["target"] = int(tpol.act(obs["target"]))
            before = raw.vehicles["ego"]
            obs, _, terms, truncs, _ = raw.step(acts)
            o1, r, term, trunc, info = ego.step(a)
            np.testing.assert_array_equal(o1, obs["ego"])
            assert (term, trunc) == (terms["ego"], truncs["ego"])
            assert info["r_progress"] == pytest.approx(0.05 * (raw.vehicles["ego"].s - before.s))
            assert r == pytest.approx(info["reward"])
            done = term or trunc
        assert info["r_collision"] == (-10.0 if raw.collided else 0.0)


def test_make_env_passes_check_env_specs(small_suite):
    from torchrl.envs.utils import check_env_specs
    env = common.make_env(BaselineConfig(), small_suite)
    check_env_specs(env, seed=0)
    td = env.rollout(500)
    assert td["next", "done"][-1].item() and td["action"].dtype == torch.int64
    with pytest.raises(ValueError, match="backend 'vector' is not one of gym, batched"):
        common.make_env(BaselineConfig(), small_suite, backend="vector")


def test_config_overrides_and_errors():
    from agents.baselines.ppo import PPOConfig
    cfg = common.resolve_config(PPOConfig, {"epochs": 2}, frames=123, seed=None)
    assert cfg.epochs == 2 and cfg.base.frames == 123 and cfg.base.seed == 0
    with pytest.raises(ConfigError, match="unknown config field 'epoch'"):
        common.resolve_config(PPOConfig, {"epoch": 2})
    with pytest.raises(ConfigError, match="BaselineConfig.reward"):
        BaselineConfig(reward="speed")
    with pytest.raises(ValueError, match="unknown algorithm 'sac'"):
        common.algo_module("sac")


@pytest.fixture
def run_dir(tmp_path, small_suite):
    from agents.baselines import ppo
    cfg = ppo.PPOConfig.from_dict({"base": {"frames": 200, "frames_per_batch": 200}, "minibatch": 100})
    ppo.train(cfg, out_dir=tmp_path, progress=False, scenarios=small_suite)
    return tmp_path


def test_checkpoint_round_trip(run_dir):
    net, cfg, meta = common.load_net(run_dir)
    sd = torch.load(run_dir / common.WEIGHTS, weights_only=True)
    for k, v in net.state_dict().items():
        assert torch.equal(v, sd[k])
    assert meta["algo"] == "ppo" and cfg.base.frames == 200
    # save again and reload: same scores
    common.save_run(run_dir / "again", "ppo", cfg, net)
    net2, cfg2, _ = common.load_net(run_dir / "again")
    x = torch.randn(7, 20) * 10
    assert torch.equal(net(x), net2(x)) and cfg2 == cfg
    assert not list(run_dir.glob("*.tmp")), "atomic writes leave no temporary files"


def _rehash(run_dir) -> None:
    """Record the current policy.pt's SHA-256 in baseline.json (to reach the checks after the checksum)."""
    meta = json.loads((run_dir / common.MARKER).read_text())
    meta["sha256"][common.WEIGHTS] = common.sha256_hex((run_dir / common.WEIGHTS).read_bytes())
    (run_dir / common.MARKER).write_text(json.dumps(meta))


def test_malformed_checkpoints_are_rejected(run_dir, tmp_path_factory):
    env = IntersectionEnv()
    with pytest.raises(BaselineCheckpointError, match="not a baseline run directory"):
        common.load_policy(tmp_path_factory.mktemp("empty"), env)
    (run_dir / common.WEIGHTS).write_bytes(b"not a torch file")
    with pytest.raises(BaselineCheckpointError, match="fails its SHA-256 check"):
        common.load_policy(run_dir, env)
    _rehash(run_dir)
    with pytest.raises(BaselineCheckpointError, match="not a weights-only state_dict"):
        common.load_policy(run_dir, env)
    torch.save({"mlp.0.weight": torch.zeros(3, 3)}, run_dir / common.WEIGHTS)
    _rehash(run_dir)
    with pytest.raises(BaselineCheckpointError, match="does not fit the ppo network"):
        common.load_policy(run_dir, env)
    # a pickled object (not a state_dict) is refused by weights_only loading
    torch.save({"obj": object()}, run_dir / common.WEIGHTS)
    _rehash(run_dir)
    with pytest.raises(BaselineCheckpointError, match="not a weights-only state_dict"):
        common.load_policy(run_dir, env)
    meta = json.loads((run_dir / common.MARKER).read_text())
    (run_dir / common.MARKER).write_text(json.dumps(dict(meta, schema=99)))
    with pytest.raises(BaselineCheckpointError, match="unknown schema"):
        common.load_policy(run_dir, env)
    (run_dir / common.MARKER).write_text("{")
    with pytest.raises(BaselineCheckpointError, match="not valid JSON"):
        common.load_policy(run_dir, env)


def _flip_exponent_bit(run_dir) -> tuple[str, float, float]:
    """Flip the top exponent bit of the first weight of policy.pt in place (a float32 w becomes
    about w * 2**128: -0.1125 -> -3.8e37); returns (key, value before, value after)."""
    sd = torch.load(run_dir / common.WEIGHTS, weights_only=True)
    key = next(k for k, v in sd.items() if k.endswith("weight"))
    data = bytearray((run_dir / common.WEIGHTS).read_bytes())
    raw = sd[key].flatten()[:4].numpy().tobytes()
    at = data.find(raw)
    assert at >= 0 and data.find(raw, at + 1) < 0, "the weight's bytes are found once in the file"
    data[at + 3] ^= 0x40  # little-endian float32: byte 3 holds the sign and the top exponent bits
    (run_dir / common.WEIGHTS).write_bytes(bytes(data))
    after = torch.load(run_dir / common.WEIGHTS, weights_only=True)[key].flatten()[0].item()
    return key, sd[key].flatten()[0].item(), after


def test_a_flipped_bit_in_the_weights_is_refused_at_load(run_dir, capsys, tmp_path_factory):
    meta = json.loads((run_dir / common.MARKER).read_text())
    assert meta["schema"] == common.SCHEMA == 2
    assert set(meta["sha256"]) == {common.WEIGHTS, common.STATE}  # the PPO run's critic too
    assert meta["sha256"][common.WEIGHTS] == common.sha256_hex((run_dir / common.WEIGHTS).read_bytes())
    key, before, after = _flip_exponent_bit(run_dir)
    assert abs(after) > 1e30 * abs(before)  # torch alone loads it without a word
    with pytest.raises(BaselineCheckpointError, match="fails its SHA-256 check") as exc:
        common.load_policy(run_dir, IntersectionEnv())
    assert str(run_dir / common.WEIGHTS) in str(exc.value) and "\n" not in str(exc.value)
    from aseq_marl.cli import main
    out = tmp_path_factory.mktemp("eval") / "e.json"
    assert main(["eval", "--policy", str(run_dir), "--scenarios", "paper", "--no-oracle", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "policy.pt" in err and "SHA-256" in err and not out.exists()


def test_weights_without_their_checksum(run_dir):
    """Schema 1 (before the checksum) loads with a warning; a schema-2 file without one is refused."""
    meta = json.loads((run_dir / common.MARKER).read_text())
    old = {k: v for k, v in meta.items() if k != "sha256"}
    (run_dir / common.MARKER).write_text(json.dumps(dict(old, schema=1)))
    with pytest.warns(common.UnverifiedWeightsWarning, match="loaded unverified"):
        assert isinstance(common.load_policy(run_dir, IntersectionEnv()), common.GreedyPolicy)
    (run_dir / common.MARKER).write_text(json.dumps(old))
    with pytest.raises(BaselineCheckpointError, match="records no SHA-256 of policy.pt"):
        common.load_policy(run_dir, IntersectionEnv())


def test_action_set_mismatch_is_rejected(run_dir):
    cfg = {"world": {"ego": {"actions": {"values": [-3.0, 0.0, 3.0]}, "jerk_limit_mps3": None}}}
    env = IntersectionEnv(config=cfg)
    assert len(env.accelerations("ego")) == 3
    with pytest.raises(BaselineCheckpointError, match="trained with actions"):
        common.load_policy(run_dir, env)


def test_eval_plays_a_baseline_run_dir(run_dir):
    from aseq_marl.experiments import evaluate_policy, make_policy
    pol = make_policy(str(run_dir), IntersectionEnv())
    assert isinstance(pol, common.GreedyPolicy)
    out = evaluate_policy(str(run_dir), "paper", oracle_ratio=False)
    assert len(out["scenarios"]) == len(IntersectionEnv().scenarios)


def test_cli_baselines_train(tmp_path, capsys):
    from aseq_marl.cli import main
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"base": {"frames_per_batch": 100, "suite": {"n": 4}}, "minibatch": 50}))
    assert main(["baselines", "train", "--algo", "ppo", "--frames", "100", "--seed", "3", "--config", str(cfg),
                 "--out", str(tmp_path / "run"), "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 100
    meta = json.loads((tmp_path / "run" / common.MARKER).read_text())
    assert meta["config"]["base"]["seed"] == 3 and meta["config"]["base"]["suite"]["n"] == 4
    assert main(["baselines", "train", "--algo", "ppo", "--config", str(tmp_path / "missing.json"),
                 "--out", str(tmp_path / "x")]) == 2


def test_plateau_frames():
    rets = [0.0] * 300 + [1.0] * 300
    frames = list(range(10, 6010, 10))
    at = common.plateau_frames(frames, rets, window=100)
    assert 3000 < at <= 4000
    assert common.plateau_frames(frames[:10], rets[:10]) is None


def test_importing_the_common_module_and_the_cli_stays_light():
    """torch/torchrl are imported only by the functions that train or load (import costs ~5 s)."""
    import subprocess
    import sys
    code = ("import sys, agents.baselines.common, aseq_marl.cli, aseq_marl.experiments; "
            "print(sorted(m for m in ('torch', 'torchrl', 'tensordict') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.slow
def test_aseq_reward_option():
    """``reward="aseq"``: each step's reward is the shaped eq19 reward, R - 1 with R in (0, 1],
    plus the collision penalty on the collision step (building the ToM model takes ~20 s)."""
    from aseq_marl.method.reward import ASEQRewardConfig
    from aseq_marl.tom_fit import default_model
    from envs.scenarios import load_scenarios
    with pytest.raises(ValueError, match="needs a fitted ToM network"):
        EgoEnv(load_scenarios("paper"), reward="aseq")
    env = EgoEnv(load_scenarios("paper"), reward="aseq", tom_model=default_model())
    env.reset(seed=0, options={"scenario": "case_a"})
    rewards, done = [], False
    hold = env.inner.accelerations("ego").index(0.0)
    while not done:
        _, r, term, trunc, info = env.step(hold)  # hold the speed into the malicious target
        rewards.append(r)
        done = term or trunc
    assert env.inner.collided and info["r_collision"] < 0
    pen, sc = ASEQRewardConfig().collision_penalty, ASEQRewardConfig().step_cost
    assert pen - 1.0 - sc < rewards[-1] <= pen - sc  # holding 0 m/s^2: no jerk cost
    assert all(-1.0 - sc < r <= -sc for r in rewards[:-1])


# -- network sizes are bounded (issue 29) ---------------------------------------------------------

def test_an_absurd_hidden_layer_width_is_refused_naming_the_field():
    """hidden_units = 100000000 used to end in torch's 'can't allocate memory'."""
    with pytest.raises(ConfigError, match=r"BaselineConfig\.hidden_units must be <= 4096"):
        BaselineConfig(hidden_units=100_000_000)
    with pytest.raises(ConfigError, match=r"BaselineConfig\.hidden_units = 4096 with hidden_layers = 3 gives about"):
        BaselineConfig(hidden_units=4096, hidden_layers=3)
    assert BaselineConfig(hidden_units=4096, hidden_layers=2).hidden_units == 4096


def test_an_algorithm_config_file_with_an_absurd_size_is_refused():
    from agents.baselines.dqn import DQNConfig
    with pytest.raises(ConfigError, match="hidden_units must be <= 4096"):
        common.resolve_config(DQNConfig, {"base": {"hidden_units": 100_000_000}})
    with pytest.raises(ConfigError, match="buffer_frames must be <= 10000000"):
        DQNConfig.from_dict({"buffer_frames": 10**12})


def test_a_baseline_run_file_that_repeats_a_key_or_is_a_fifo_is_refused(tmp_path):
    import os
    (tmp_path / common.MARKER).write_text('{"schema": 1, "schema": 1}')
    with pytest.raises(BaselineCheckpointError, match="duplicate key 'schema'"):
        common.read_meta(tmp_path)
    fifo = tmp_path / "fifo"
    fifo.mkdir()
    os.mkfifo(fifo / common.MARKER)
    with pytest.raises(BaselineCheckpointError, match="is a FIFO"):
        common.read_meta(fifo)
