"""The aseq command line: help, simulate, eval, train and clear errors."""

import json

import pytest

from aseq_marl.cli import build_parser, main


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("simulate", "train", "eval", "reproduce", "tom", "replay", "bench"):
        assert cmd in out


@pytest.mark.parametrize("cmd", ["simulate", "train", "eval", "reproduce", "replay", "bench"])
def test_each_command_has_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0


def test_simulate_prints_metrics_per_scenario(capsys):
    assert main(["simulate", "--scenarios", "paper", "--ego-policy", "constant"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == ["case_a", "case_b", "case_c", "case_d_25", "case_d_50"]
    assert all(r["collided"] for r in rows)  # nobody brakes: every paper case is a real conflict


def test_simulate_bad_scenario_file_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[scenario]]\nname = "x"\nego = { distance_to_conflict_m = -1.0, speed_mps = 10.0 }\n'
                   'target = { distance_to_conflict_m = 50.0, speed_mps = 10.0 }\n')
    assert main(["simulate", "--scenarios", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "scenario 'x'" in err and "ego.distance_to_conflict_m" in err


def test_eval_writes_required_fields(tmp_path, capsys):
    out = tmp_path / "e.json"
    assert main(["eval", "--scenarios", "paper", "--policy", "brake", "--out", str(out), "--no-oracle"]) == 0
    data = json.loads(out.read_text())
    for row in data["scenarios"]:
        assert {"name", "collided", "crossing_time_s", "min_speed_mps", "comfort_index", "min_distance_m"} <= set(row)
    assert data["summary"]["collisions"] == 0


def test_eval_on_a_wide_suite_spec_reports_the_comfort_measures(tmp_path, capsys):
    out = tmp_path / "w.json"
    assert main(["eval", "--scenarios", "wide:3:31:lawful", "--policy", "yielding", "--out", str(out), "--no-oracle"]) == 0
    data = json.loads(out.read_text())
    assert [r["name"] for r in data["scenarios"]] == ["wide_law_0000", "wide_law_0001", "wide_law_0002"]
    for row in data["scenarios"]:
        assert row["peak_jerk_mps3"] == pytest.approx(row["peak_accel_change_mps2"] / 0.1)
        assert 0.0 <= row["mean_abs_jerk_mps3"] <= row["comfort_index"] + 1e-9  # mean |x| <= RMS x
    for key in ("comfort_index", "mean_abs_jerk_mps3", "peak_accel_change_mps2"):
        assert {"mean", "ci95", "median", "p95"} <= set(data["summary"][key])
    assert main(["eval", "--scenarios", "wide:3", "--policy", "brake", "--out", str(tmp_path / "x.json")]) == 2
    assert "KIND:N:SEED" in capsys.readouterr().err


def test_eval_unknown_policy(tmp_path, capsys):
    assert main(["eval", "--policy", "nonsense", "--out", str(tmp_path / "x.json")]) == 2
    assert "unknown policy 'nonsense'" in capsys.readouterr().err


def test_eval_corrupt_checkpoint(tmp_path, capsys):
    ck = tmp_path / "c.npz"
    ck.write_bytes(b"garbage")
    assert main(["eval", "--policy", str(ck), "--out", str(tmp_path / "x.json")]) == 2
    assert "corrupt" in capsys.readouterr().err


def test_train_then_eval_with_oracle_ratio(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--out", str(run), "--ablation", "A", "--episodes", "5", "--quiet"]) == 0
    for f in ("checkpoint.npz", "config.json", "learning_curve.csv", "learning_curve.png"):
        assert (run / f).is_file()
    out = tmp_path / "e.json"
    assert main(["eval", "--scenarios", "paper", "--policy", str(run), "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert "crossing_time_ratio_to_oracle" in data["summary"]
    assert all(r["oracle_crossing_time_s"] for r in data["scenarios"])


def test_train_rejects_unknown_config_field(tmp_path, capsys):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"qlearning": {"alpah": 0.1}}))
    assert main(["train", "--out", str(tmp_path / "r"), "--config", str(cfg), "--quiet"]) == 2
    assert "alpah" in capsys.readouterr().err


def test_parser_builds():
    assert build_parser().prog == "aseq"


def test_train_record_every_writes_verified_recordings(tmp_path, capsys):
    import subprocess
    import sys
    from pathlib import Path
    run = tmp_path / "run"
    assert main(["train", "--out", str(run), "--ablation", "B", "--episodes", "4", "--record-every", "2", "--quiet"]) == 0
    files = sorted((run / "recordings").glob("*.rrd"))
    assert [f.name.split("_")[1] for f in files] == ["000002", "000004"]
    rerun = Path(sys.executable).with_name("rerun")
    out = subprocess.run([str(rerun), "rrd", "verify", *map(str, files)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_scenarios_generate_round_trips_through_eval(tmp_path, capsys):
    from envs.scenarios import load_scenarios, random_suite
    f = tmp_path / "suite.toml"
    assert main(["scenarios", "--n", "5", "--seed", "3", "--behaviors", "malicious:0.5,lawful:0.5", "--out", str(f)]) == 0
    assert load_scenarios(f) == random_suite(5, 3, behaviors={"malicious": 0.5, "lawful": 0.5})
    assert main(["scenarios", "--behaviors", "kamikaze", "--n", "2"]) == 2
    assert "kamikaze" in capsys.readouterr().err


def test_train_on_a_scenario_file_with_a_fitted_tom_model(tmp_path, capsys):
    """'aseq train --scenarios FILE --tom-model FILE': the run trains on that suite with that
    network, its config.json names both, and the config.json is accepted back by --config."""
    suite = tmp_path / "mix.toml"
    assert main(["scenarios", "--n", "3", "--seed", "5", "--behaviors", "deceptive:1,lawful:1", "--out", str(suite)]) == 0
    tom_file = tmp_path / "tom.json"
    assert main(["tom", "fit", "--out", str(tom_file), "--episodes", "30", "--seed", "1"]) == 0
    run = tmp_path / "run"
    assert main(["train", "--out", str(run), "--episodes", "4", "--quiet", "--scenarios", str(suite),
                 "--tom-model", str(tom_file)]) == 0
    doc = json.loads((run / "config.json").read_text())
    assert doc["agent"]["suite"]["file"] == str(suite.resolve())
    assert doc["agent"]["tom"]["model_file"] == str(tom_file.resolve())
    curve = (run / "learning_curve.csv").read_text()
    assert "rand_000" in curve and "train_" not in curve
    again = tmp_path / "again"
    assert main(["train", "--out", str(again), "--config", str(run / "config.json"), "--quiet"]) == 0
    assert json.loads((again / "config.json").read_text())["agent"] == doc["agent"]
    capsys.readouterr()
    assert main(["train", "--out", str(tmp_path / "bad"), "--episodes", "2", "--quiet", "--ablation", "A",
                 "--tom-order", "1"]) == 2
    assert "conflicts with ablation 'A'" in capsys.readouterr().err
