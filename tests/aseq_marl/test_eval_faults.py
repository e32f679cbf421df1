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
