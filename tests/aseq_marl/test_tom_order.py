"""``aseq tom-order`` (aseq_marl.tom_order): configs per order, the table and goal check, a tiny real run."""

from __future__ import annotations

import json
import math

import pytest

from aseq_marl import tom_order
from aseq_marl.cli import main


def test_order_config_maps_order_zero_to_case_b_and_higher_orders_to_case_c(tmp_path):
    f = str(tmp_path / "suite.toml")
    c0, c1, c3 = (tom_order.order_config(k, 50, f) for k in (0, 1, 3))
    assert (c0.ablation, c0.tom_order, c0.env.standard.adaptive_weights) == ("B", 0, True)
    assert (c1.ablation, c1.tom_order) == ("C", 1) and (c3.ablation, c3.tom_order) == ("C", 3)
    assert c3.suite.file == f and c3.qlearning.episodes == 50
    assert c3.replace(tom=c3.tom.replace(order=1)) == c1  # nothing else differs between orders


def _run(order, seed, coll, times, target="deceptive"):
    return {"order": order, "seed": seed, "targets": {target: {"collisions": coll, "timeouts": 0, "episodes": 4,
                                                              "crossing_times_s": times}}}


def test_summary_and_goal_check_on_known_numbers():
    oracle = {"deceptive": {"crossing_times_s": [4.0, 4.0, 4.0, 4.0], "collisions": 0, "episodes": 4}}
    runs = [_run(1, 0, 2, [5.0, 5.0, None, 6.0]), _run(1, 1, 3, [5.0, 5.0, 5.0, 5.0]),
            _run(2, 0, 1, [5.0, 5.0, 5.0, 5.0]), _run(2, 1, 0, [6.0, 6.0, 6.0, 6.0])]
    rows = tom_order.summarize(runs, oracle, [1, 2], ["deceptive"])
    r1, r2 = rows
    assert r1["collisions"] == [2, 3] and r1["collisions_mean_ci"][0] == 2.5
    assert r1["crossing_time_s"] == pytest.approx([16 / 3, 5.0])
    assert r2["ratio_to_oracle"] == pytest.approx([1.25, 1.5])
    lines = "\n".join(tom_order.goal_check(rows))
    assert "collisions per seed [1, 0]" in lines and "goal ≤ 1 per seed: met" in lines
    runs[2] = _run(2, 0, 2, [5.0] * 4)
    assert "not met" in "\n".join(tom_order.goal_check(tom_order.summarize(runs, oracle, [1, 2], ["deceptive"])))
    md = tom_order.table_markdown(rows, oracle, {"deceptive": True})
    assert "| deceptive | 2 | 1 / 0 of 4 |" in md


def test_a_tiny_real_run_writes_the_report_table_and_plot(tmp_path, capsys):
    out = tmp_path / "exp"
    args = ["tom-order", "--orders", "0", "2", "--targets", "deceptive", "reactive", "--seeds", "1",
            "--episodes", "12", "--eval-n", "2", "--train-n", "4", "--workers", "1", "--out", str(out), "--quiet"]
    assert main(args) == 0
    report = (out / "report.md").read_text()
    for target in ("deceptive", "reactive"):
        for k in (0, 2):
            assert f"| {target} | {k} |" in report
    res = json.loads((out / "results.json").read_text())  # strict JSON: no NaN
    assert res["orders"] == [0, 2] and res["held_out"] == {"deceptive": True, "reactive": True}
    assert {(r["target"], r["order"]) for r in res["rows"]} == {(t, k) for t in ("deceptive", "reactive") for k in (0, 2)}
    assert all(r["episodes"] == 2 for r in res["rows"])
    assert (out / "tom_order.png").stat().st_size > 1000
    cfg = json.loads((out / "runs" / "order2_seed0" / "config.json").read_text())["agent"]
    assert cfg["tom"]["order"] == 2 and cfg["suite"]["file"].endswith("train_suite.toml")
    # the training mix holds both behaviours; the held-out suites are not in it
    train = (out / "train_suite.toml").read_text()
    assert 'behavior = "deceptive"' in train and 'behavior = "reactive"' in train and "eval_" not in train
    # a second call on the same folder needs --resume, and then keeps the finished jobs
    assert main(args) == 2
    before = (out / "runs" / "order2_seed0" / "checkpoint.npz").stat().st_mtime_ns
    assert main(args + ["--resume"]) == 0
    assert (out / "runs" / "order2_seed0" / "checkpoint.npz").stat().st_mtime_ns == before
    assert json.loads((out / "results.json").read_text())["rows"] == res["rows"]
    # --collect trains nothing: the report from the finished jobs, naming the missing ones
    collect = list(args)
    collect[collect.index("--orders") + 1:collect.index("--orders") + 3] = ["0", "1", "2"]
    assert main(collect + ["--collect", "--no-oracle"]) == 0
    assert not (out / "runs" / "order1_seed0" / "checkpoint.npz").exists()
    report = (out / "report.md").read_text()
    assert "Not finished (left out of the table): order 1 seed 0" in report and "| deceptive | 2 |" in report and "| deceptive | 1 |" not in report


@pytest.mark.parametrize("extra,needle", [(["--targets", "kamikaze"], "kamikaze"),
                                          (["--orders", "1", "1"], "--orders"),
                                          (["--orders", "12"], "--orders")])
def test_bad_arguments_are_one_line_errors(tmp_path, capsys, extra, needle):
    assert main(["tom-order", "--out", str(tmp_path / "x"), "--quiet", *extra]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()  # refused before the folder is made


@pytest.mark.parametrize("make", [False, True])
def test_collect_without_finished_jobs_is_an_error_not_an_oracle_run(tmp_path, capsys, make):
    out = tmp_path / "x"
    if make:
        (out / "runs" / "order1_seed0").mkdir(parents=True)  # a job that never finished
    assert main(["tom-order", "--out", str(out), "--collect", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--collect" in err and "no finished tom-order job" in err and err.count("\n") == 1
    assert out.exists() == make


def test_clean_makes_strict_json():
    assert tom_order._clean({"a": [math.nan, 1.0, (math.inf, 2)]}) == {"a": [None, 1.0, [None, 2]]}


def test_any_registered_behaviour_or_scenario_file_is_a_target(tmp_path):
    """A behaviour registered later (e.g. 'learned') plugs in by name; a scenario file is a target too."""
    from agents import registry
    from agents.scripted import Lawful
    from envs.scenarios import dump_scenarios, random_suite

    class Shy(Lawful):
        name = "shy_test"

    registry.register_behavior("shy_test", Shy)
    try:
        f = tmp_path / "mine.toml"
        f.write_text(dump_scenarios(random_suite(3, 5, behaviors={"aggressive": 1.0}, prefix="mine")))
        train, evals, held = tom_order._target_suites(["shy_test", "lawful", str(f)], 10, 4)
        assert set(evals) == {"shy_test", "lawful", "mine"} and held == {"shy_test": True, "lawful": True, "mine": False}
        assert {sc.target.behavior for sc in evals["shy_test"]} == {"shy_test"} and len(evals["lawful"]) == 4
        assert {sc.target.behavior for sc in train} == {"shy_test", "lawful", "aggressive"} and len(train) == 13
        names = {sc.name for sc in train}
        assert not names & {sc.name for sc in evals["lawful"]}  # held out
    finally:
        registry._BEHAVIORS.pop("shy_test", None)
