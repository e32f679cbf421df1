"""aseq generalize: ASEQ trained in both worlds and a baseline trained at the roundabout, all
evaluated at the roundabout (the intersection-trained ones at the intersection too), the oracle as a row."""

from __future__ import annotations

import json
import math

import pytest

from aseq_marl.cli import main
from aseq_marl.generalize import _probe, _seed_means, trained_layout
from aseq_marl.metrics import EpisodeMetrics


def _m(collided=False, t=5.0, v=3.0, jerk=2.0, d=4.0):
    return EpisodeMetrics("x", collided, t, v, jerk, d)


def test_seed_means_count_collisions_timeouts_and_the_oracle_ratio():
    runs = [_m(), _m(collided=True, t=None, d=0.0), _m(t=None), _m(t=10.0, d=8.0)]
    oracle = [_m(t=4.0), _m(t=4.0), _m(t=4.0), _m(t=5.0)]
    s = _seed_means(runs, oracle)
    assert s["episodes"] == 4
    assert s["collision_rate"] == 0.25 and s["timeout_rate"] == 0.25
    assert s["crossing_time_s"] == pytest.approx(7.5)  # over the episodes that crossed
    assert s["min_distance_m"] == pytest.approx((4.0 + 4.0 + 8.0) / 3)  # collision-free episodes only
    assert s["ratio_to_oracle"] == pytest.approx((5.0 / 4.0 + 10.0 / 5.0) / 2)  # both crossed
    assert math.isnan(_seed_means([_m(t=None)], [_m()])["crossing_time_s"])


def test_generalize_trains_in_both_worlds_and_writes_the_report(tmp_path, capsys):
    dqn = tmp_path / "dqn_rb"
    (tmp_path / "dqn.json").write_text(json.dumps({"base": {"env": {"world": {"layout": "roundabout"}}}}))
    assert main(["baselines", "train", "--algo", "dqn", "--frames", "300", "--config", str(tmp_path / "dqn.json"),
                 "--out", str(dqn), "--quiet"]) == 0
    assert trained_layout(dqn) == "roundabout"
    out = tmp_path / "gen"
    assert main(["generalize", "--out", str(out), "--episodes", "10", "--seeds", "0", "--n-malicious", "2",
                 "--n-other", "1", "--workers", "1", "--baseline", f"DQN={dqn}", "--quiet"]) == 0
    assert trained_layout(out / "train_roundabout_C_seed0") == "roundabout"
    assert trained_layout(out / "train_intersection_C_seed0") == "intersection"
    report = (out / "report.md").read_text()
    for row in ("ASEQ-C (intersection → roundabout)", "ASEQ-C (roundabout → roundabout)",
                "ASEQ-C (intersection → intersection)", "DQN (roundabout → roundabout)", "oracle (roundabout)",
                "oracle (intersection)", "The paper's claim"):
        assert row in report, row
    assert "DQN (roundabout → intersection)" not in report  # a roundabout run is evaluated there only
    res = json.loads((out / "results.json").read_text())
    rows = {(r["framework"], r["trained"], r["evaluated"]): r for r in res}
    oracle = rows[("oracle", "-", "roundabout")]
    assert oracle["random"][0]["collision_rate"] == 0.0 and oracle["random"][0]["ratio_to_oracle"] == 1.0
    assert oracle["random"][0]["episodes"] == 2 + 3 * 1
    assert set(rows[("ASEQ-C", "roundabout", "roundabout")]["per_behaviour"]) == {
        "malicious", "lawful", "aggressive", "deceptive"}
    assert (out / "speed_case_c_roundabout.png").stat().st_size > 1000
    capsys.readouterr()
    assert main(["generalize", "--out", str(tmp_path / "x"), "--baseline", "nonsense"]) == 2
    assert "NAME=RUN_DIR" in capsys.readouterr().err


def test_probe_reads_the_action_taken_at_half_a_second():
    from aseq_marl.episode import run_episode
    from envs import roundabout_v0

    class Brake:
        def reset(self, seed=None):
            pass

        def act(self, obs):  # accelerate for 0.5 s, then brake at -4 m/s²
            self.t = getattr(self, "t", -1) + 1
            return 9 if self.t < 5 else 2

    env = roundabout_v0.parallel_env(config={"world": {"layout": "roundabout",
                                                       "ego": {"jerk_limit_mps3": None, "actions": {"step": 1.0}}}})
    log = run_episode(env, {"ego": Brake()}, seed=0, scenario="case_c")  # the paper's world: grid, instant actuator
    p = _probe(log)
    assert p["accel_mps2"] == -4.0 and p["speed_mps"] == pytest.approx(10.0 + 3.0 * 0.5)


def test_eval_plays_in_the_chosen_world(tmp_path, capsys):
    times = {}
    for world in ("intersection", "roundabout"):
        out = tmp_path / f"{world}.json"
        assert main(["eval", "--policy", "oracle", "--scenarios", "paper", "--world", world, "--out", str(out),
                     "--quiet"]) == 0
        res = json.loads(out.read_text())
        assert res["world"] == world
        times[world] = {r["name"]: r["crossing_time_s"] for r in res["scenarios"]}
    # the same scenario, a longer way through the ring (32.8 m from the conflict point to clear, 7.2 m)
    assert times["roundabout"]["case_c"] > times["intersection"]["case_c"] + 1.0
    capsys.readouterr()


def test_the_claim_lists_each_seeds_half_step_acceleration_as_it_is():
    """The paper's "decelerates fastest at 0.5 s" line: per-seed accelerations on the 0.5 m/s^2
    grid are printed as they are (-1.5 is not rounded to -2), and the hardest braker is named."""
    from aseq_marl.generalize import EVAL_WORLD, _claim
    table = [("ASEQ-C (roundabout → roundabout)", None, EVAL_WORLD, {"probe": [{"accel_mps2": a} for a in (-1.5, -1.0, -2.0)]}),
             ("PG (roundabout → roundabout)", None, EVAL_WORLD, {"probe": [{"accel_mps2": 0.5}]})]
    text = _claim(table)
    assert "-1.50 (seeds: -1.5, -1, -2)" in text and "+0.50 (seeds: +0.5)" in text
    assert "hardest mean braking at 0.5 s is ASEQ-C (roundabout → roundabout)'s" in text


@pytest.mark.parametrize("text", ["{oops", "[]", '{"schema": 1, "algo": "dqn", "config": {"base": []}}'])
def test_a_bad_baseline_json_is_named_before_anything_is_written(tmp_path, capsys, text):
    run = tmp_path / "ppo"
    run.mkdir()
    (run / "baseline.json").write_text(text)
    out = tmp_path / "g"
    assert main(["generalize", "--out", str(out), "--baseline", f"PPO={run}", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "baseline.json" in err and "internal error" not in err
    assert not out.exists()
