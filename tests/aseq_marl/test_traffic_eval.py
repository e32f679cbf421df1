"""Evaluating an ego among traffic: run_traffic_episode, evaluate_traffic and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents.policy import Leading
from agents.scripted import make_ego_policy
from aseq_marl.episode import VEHICLE_COLUMNS, run_traffic_episode
from aseq_marl.traffic_eval import evaluate_traffic, is_traffic_suite
from envs.scenarios import load_scenarios
from envs.traffic import TrafficEnv


def test_a_traffic_episode_logs_every_vehicle_with_its_role_and_route():
    env = TrafficEnv(load_scenarios("traffic:2:4:5"))
    log = run_traffic_episode(env, {"ego": Leading(make_ego_policy("yielding", env.accelerations("ego")))}, seed=0)
    assert sorted(log.vehicles) == ["ego", "target", "traffic_0", "traffic_1", "traffic_2"]
    assert log.roles["ego"] == "ego" and log.roles["traffic_1"] == "traffic" and log.behaviors["target"] == "malicious"
    assert log.routes["ego"] == "S:straight"
    for cols in log.vehicles.values():
        for c in VEHICLE_COLUMNS + ("applied",):
            assert len(cols[c]) == len(log.time_s)
    # traffic moves by itself and leaves the world once it has cleared the junction
    t0 = log.vehicles["traffic_0"]
    assert t0["s"][-1] > t0["s"][0]
    gone = ~t0["alive"].astype(bool)
    if gone.any():
        assert log.cleared_time_s["traffic_0"] is not None or any("traffic_0" in c for c in log.collisions)


def test_a_target_among_traffic_watches_the_ego():
    """The malicious target reads its duel against the ego, not the env's most relevant slot."""
    from agents.policy import watching
    env = TrafficEnv(load_scenarios("traffic:1:4:6"))
    obs, _ = env.reset(seed=0)
    seen = []

    class Spy:
        def act(self, o):
            seen.append(o)
            return 0

    pol = watching(Spy(), env, "target", "ego")
    pol.act(obs["target"])
    ego_x = env.poses()[0][env.vehicle_of("ego")]
    assert seen[0].shape == (20,) and seen[0][8] == pytest.approx(ego_x, abs=1e-3)


def test_evaluate_traffic_reports_avoidable_collisions_and_the_oracle(tmp_path):
    out = tmp_path / "e.json"
    res = evaluate_traffic("constant", "traffic:3:2:4", out=out, record_dir=tmp_path / "rec")
    assert json.loads(out.read_text())["summary"] == res["summary"]
    s = res["summary"]
    assert s["episodes"] == 3 and s["vehicles"] == [4]
    for row in res["scenarios"]:
        assert {"collided", "crossing_time_s", "oracle_crossing_time_s", "comfort_index", "avoidable"} <= set(row)
        assert row["avoidable"] == (row["oracle_crossing_time_s"] is not None)
    assert s["avoidable_collisions"] == sum(r["collided"] and r["avoidable"] for r in res["scenarios"])
    assert len(list((tmp_path / "rec").glob("*.rrd"))) == 3


def test_policies_that_cannot_play_among_traffic_are_refused_by_name():
    with pytest.raises(ValueError, match="cannot play among traffic"):
        evaluate_traffic("aseq", "traffic:1:2:3", oracle=False)
    assert is_traffic_suite("traffic:2:1:3") and not is_traffic_suite("paper")


def test_cli_eval_and_simulate_on_a_traffic_suite(tmp_path, capsys):
    from aseq_marl.cli import main
    assert main(["eval", "--policy", "yielding", "--scenarios", "traffic:2:3:4", "--out", str(tmp_path / "e.json"),
                 "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 2 and "avoidable_collisions" in summary
    assert main(["simulate", "--scenarios", "traffic:2:3:4", "--ego-policy", "brake"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 2 and all(np.isfinite(r["min_speed_mps"]) for r in rows)
