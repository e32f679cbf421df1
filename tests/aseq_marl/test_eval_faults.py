"""aseq eval --faults, its JSON lines, and the fault table."""

import json

import pytest

from aseq_marl.cli import main
from aseq_marl.experiments_faults import fault_table, format_fault_table


def test_eval_with_faults_writes_lines_and_summary(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(["eval", "--policy", "yielding", "--out", str(out), "--faults", "noise=0.5,latency=1,drop=0.1,delay=1",
               "--quiet"])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["faults"] == {"noise_pos_m": 0.5, "noise_speed_mps": 0.5, "latency_steps": 1, "drop_prob": 0.1,
                             "action_delay_steps": 1}
    lines = [json.loads(x) for x in out.with_suffix(".jsonl").read_text().splitlines()]
    # one line per episode as it finished: the policy's, then the oracle reference's
    assert [x["policy"] for x in lines] == ["yielding"] * 5 + ["oracle"] * 5
    assert [x["name"] for x in lines[:5]] == [r["name"] for r in res["scenarios"]]
    assert [x["crossing_time_s"] for x in lines[:5]] == [r["crossing_time_s"] for r in res["scenarios"]]
    assert [x["crossing_time_s"] for x in lines[5:]] == [r["oracle_crossing_time_s"] for r in res["scenarios"]]


def test_eval_faults_change_the_result(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["eval", "--policy", "yielding", "--out", str(a), "--no-oracle", "--quiet"]) == 0
    assert main(["eval", "--policy", "yielding", "--out", str(b), "--no-oracle", "--quiet",
                 "--faults", "delay=5"]) == 0
    ta = [r["crossing_time_s"] for r in json.loads(a.read_text())["scenarios"]]
    tb = [r["crossing_time_s"] for r in json.loads(b.read_text())["scenarios"]]
    assert ta != tb and "faults" not in json.loads(a.read_text())


@pytest.mark.parametrize("spec, key", [("nois=1", "nois"), ("latency=x", "latency"), ("drop=3", "drop_prob")])
def test_eval_bad_faults_is_one_line_naming_the_key(tmp_path, capsys, spec, key):
    out = tmp_path / "r.json"
    assert main(["eval", "--policy", "yielding", "--out", str(out), "--faults", spec, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err and err.startswith("aseq eval: error:")
    assert not out.exists() and not out.with_suffix(".jsonl").exists()  # checked before any work


def test_fault_table_rows_and_markdown():
    rows = fault_table({"oracle": "oracle", "constant": "constant"}, ["none", "noise=1", "delay=2"], n=6)
    assert [(r["policy"], r["faults"]) for r in rows] == [
        ("oracle", "none"), ("oracle", "noise=1"), ("oracle", "delay=2"),
        ("constant", "none"), ("constant", "noise=1"), ("constant", "delay=2")]
    by = {(r["policy"], r["faults"]): r for r in rows}
    assert all(r["episodes"] == 6 for r in rows)
    assert by["oracle", "none"]["collisions"] == 0
    # the oracle plans from the true state: observation noise cannot reach it
    assert by["oracle", "noise=1"]["crossing_times_s"] == by["oracle", "none"]["crossing_times_s"]
    # a constant-speed ego ignores its observations entirely
    assert by["constant", "noise=1"]["crossing_times_s"] == by["constant", "none"]["crossing_times_s"]
    md = format_fault_table(rows)
    assert md.count("\n") == 4 and "| delay=2 |" in md and "oracle: collisions / 6" in md


def test_episode_lines_never_overwrite_the_result(tmp_path):
    from aseq_marl.experiments import episode_lines_path
    assert episode_lines_path(tmp_path / "r.json") == tmp_path / "r.jsonl"
    assert episode_lines_path(tmp_path / "r") == tmp_path / "r.jsonl"
    assert episode_lines_path(tmp_path / "r.jsonl") == tmp_path / "r.episodes.jsonl"


def test_eval_compensate_gives_a_reactive_ego_back_its_fault_free_ride(tmp_path):
    """``--compensate``: the yielding ego predicts its latency and delay away (agents.predictor);
    against the paper's targets, which hold their speed, the prediction is exact and so are its
    crossing times: the fault-free ones; the result says it was compensated."""
    def times(name, *extra):
        out = tmp_path / f"{name}.json"
        assert main(["eval", "--policy", "yielding", "--out", str(out), "--no-oracle", "--quiet", *extra]) == 0
        res = json.loads(out.read_text())
        return res, [r["crossing_time_s"] for r in res["scenarios"]]
    _, clean = times("clean")
    late, t_late = times("late", "--faults", "latency=3,delay=2")
    comp, t_comp = times("comp", "--faults", "latency=3,delay=2", "--compensate")
    assert late["compensated"] is False and comp["compensated"] is True
    assert t_late != clean and t_comp == clean


def test_fault_table_compensated_rows_and_unknown_names():
    rows = fault_table({"y": "yielding", "y+": "yielding"}, ["none", "latency=3"], n=6, compensated=["y+"])
    by = {(r["policy"], r["faults"]): r for r in rows}
    assert by["y", "none"]["crossing_times_s"] == by["y+", "none"]["crossing_times_s"]  # nothing to predict
    assert by["y", "latency=3"]["crossing_times_s"] != by["y+", "latency=3"]["crossing_times_s"]
    with pytest.raises(ValueError, match="compensated: no policy named 'z'"):
        fault_table({"y": "yielding"}, ["none"], n=2, compensated=["z"])


def test_eval_compensate_without_dead_time_warns(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["eval", "--policy", "yielding", "--out", str(out), "--no-oracle", "--quiet", "--compensate",
                 "--faults", "noise=0.5"]) == 0
    assert "--compensate does nothing without a latency or delay" in capsys.readouterr().err


def test_eval_filter_reads_the_estimate_and_says_so(tmp_path):
    """``--filter``: the yielding ego reads a Kalman filter's estimate of its noisy observation
    (agents.estimator): other crossing times than on the raw readings; the result says it."""
    def run(name, *extra):
        out = tmp_path / f"{name}.json"
        assert main(["eval", "--policy", "yielding", "--scenarios", "random:8:3", "--out", str(out), "--no-oracle",
                     "--quiet", "--faults", "noise=1", *extra]) == 0
        res = json.loads(out.read_text())
        return res, [r["crossing_time_s"] for r in res["scenarios"]]
    raw, t_raw = run("raw")
    est, t_est = run("est", "--filter")
    both, _ = run("both", "--filter", "--compensate")
    assert raw["filtered"] is False and est["filtered"] is True and both["filtered"] and both["compensated"]
    assert t_est != t_raw


def test_eval_filter_without_noise_warns(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["eval", "--policy", "yielding", "--out", str(out), "--no-oracle", "--quiet", "--filter",
                 "--faults", "delay=1"]) == 0
    assert "--filter does nothing without noise" in capsys.readouterr().err


def test_fault_table_filtered_rows_and_unknown_names():
    rows = fault_table({"y": "yielding", "yF": "yielding", "yFC": "yielding"}, ["none", "noise=1", "latency=3"], n=6,
                       filtered=["yF", "yFC"], compensated=["yFC"])
    by = {(r["policy"], r["faults"]): r["crossing_times_s"] for r in rows}
    assert by["y", "none"] == by["yF", "none"] == by["yFC", "none"]  # no noise: nothing to filter
    assert by["y", "noise=1"] != by["yF", "noise=1"]
    assert by["yF", "noise=1"] == by["yFC", "noise=1"]  # no dead time: nothing to predict
    assert by["yF", "latency=3"] == by["y", "latency=3"] != by["yFC", "latency=3"]
    with pytest.raises(ValueError, match="filtered: no policy named 'z'"):
        fault_table({"y": "yielding"}, ["none"], n=2, filtered=["z"])


def test_aseq_faults_writes_the_table_and_its_rows(tmp_path, capsys):
    out = tmp_path / "t.md"
    rc = main(["faults", "--policy", "y=yielding", "--filter", "yF=yielding", "--n", "4", "--levels", "none;noise=1",
               "--no-baselines", "--suite-seed", "7", "--out", str(out)])
    assert rc == 0
    md = out.read_text()
    assert "y: collisions / 4" in md and "yF: collisions / 4" in md and "| noise=1 |" in md
    assert md in capsys.readouterr().out
    rows = json.loads(out.with_suffix(".json").read_text())["rows"]
    assert [(r["policy"], r["faults"]) for r in rows] == [("y", "none"), ("y", "noise=1"), ("yF", "none"),
                                                         ("yF", "noise=1")]


def test_aseq_faults_help_and_the_module_entry_point(capsys):
    with pytest.raises(SystemExit):
        main(["faults", "--help"])
    text = capsys.readouterr().out
    assert "--filter NAME=SPEC" in text and "--compensate NAME=SPEC" in text and "--filter-config" in text
    from aseq_marl import experiments_faults
    assert experiments_faults.main(["--policy", "c=constant", "--n", "2", "--levels", "none", "--no-baselines"]) == 0


@pytest.mark.parametrize("argv, words", [
    (["--filter-config", '{"accel_noise": 1}'], "'accel_noise'"),
    (["--filter-config", '{"accel_noise_mps2": -2}'], "EstimatorConfig.accel_noise_mps2"),
    (["--filter-config", "{"], "--filter-config: not JSON"),
    (["--filter", "y"], "expected NAME=SPEC"),
    (["--filter", "y=constant"], "'y' is already 'yielding'"),
])
def test_aseq_faults_bad_flags_are_one_line(argv, words, capsys):
    rc = main(["faults", "--policy", "y=yielding", "--n", "2", "--levels", "none", "--no-baselines", *argv])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err
