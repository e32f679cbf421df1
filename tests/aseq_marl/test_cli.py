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
    assert all(r["avoidable"] for r in data["scenarios"])  # the oracle crosses every paper case
    assert data["summary"]["avoidable_collisions"] == sum(r["collided"] for r in data["scenarios"])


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
    layouts = sorted((run / "recordings").glob("*.rbl"))  # the folder's one shared blueprint
    assert len(layouts) == 1
    rerun = Path(sys.executable).with_name("rerun")
    out = subprocess.run([str(rerun), "rrd", "verify", *map(str, files + layouts)], capture_output=True, text=True)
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


# ---------------------------------------------------------------- hostile input (the second probe)

def _cli(capsys, *argv):
    try:
        rc = main(list(argv))
    except SystemExit as exc:  # argparse
        rc = exc.code
    return rc, capsys.readouterr().err


DEEP = "[" * 100_000 + "]" * 100_000


@pytest.mark.parametrize("argv", [["train", "--episodes", "2", "--quiet"],
                                  ["adversary", "train", "--quiet"],
                                  ["baselines", "train", "--algo", "dqn", "--frames", "8", "--quiet"]])
def test_a_config_nested_too_deeply_is_a_one_line_error_naming_the_file(tmp_path, capsys, argv):
    cfg = tmp_path / "deep.json"
    cfg.write_text(DEEP)
    rc, err = _cli(capsys, *argv, "--out", str(tmp_path / "out"), "--config", str(cfg))
    assert rc == 2 and err.count("\n") == 1 and "deep.json" in err and "nested too deeply" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text,needle", [("null", "must hold a JSON object"), ("[1]", "must hold a JSON object"),
                                         ("{oops", "is not valid JSON"), ("\x80\x81", "is not valid JSON")])
def test_baselines_config_files_are_checked_like_trains(tmp_path, capsys, text, needle):
    cfg = tmp_path / "c.json"
    cfg.write_bytes(text.encode("latin-1"))
    rc, err = _cli(capsys, "baselines", "train", "--algo", "dqn", "--frames", "8", "--out", str(tmp_path / "o"),
                   "--config", str(cfg), "--quiet")
    assert rc == 2 and err.count("\n") == 1 and needle in err and "c.json" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("seconds", ["0", "-1", "nan", "inf", "soon"])
def test_baselines_bench_needs_a_positive_duration(capsys, seconds):
    rc, err = _cli(capsys, "baselines", "bench", "--seconds", seconds)
    assert rc == 2 and err.count("\n") == 1 and "--seconds" in err


@pytest.mark.parametrize("argv", [["simulate"], ["scenarios", "--n", "2"], ["tom", "fit", "--out", "{tmp}/m.json"]])
def test_a_negative_seed_names_the_flag(tmp_path, capsys, argv):
    rc, err = _cli(capsys, *[a.replace("{tmp}", str(tmp_path)) for a in argv], "--seed", "-1")
    assert rc == 2 and err.count("\n") == 1 and "--seed" in err and "must be >= 0" in err


def test_scenarios_behaviour_mix_names_each_behaviour_once(capsys):
    rc, err = _cli(capsys, "scenarios", "--n", "2", "--behaviors", "malicious:1,lawful:1,malicious:2")
    assert rc == 2 and err.count("\n") == 1 and "'malicious' appears more than once" in err


def test_scenarios_refuses_ranges_whose_file_would_not_load(tmp_path, capsys):
    out = tmp_path / "s.toml"
    for flags in (["--target-speed-max", "1e300"], ["--gap", "1e9"]):
        rc, err = _cli(capsys, "scenarios", "--n", "2", "--out", str(out), *flags)
        assert rc == 2 and err.count("\n") == 1 and "random_suite" in err
    assert not out.exists()


def test_a_failed_train_leaves_no_file_that_blocks_a_retry(tmp_path, capsys):
    out = tmp_path / "run"
    for bad in (["--tom-model", str(tmp_path / "missing.json")], ["--scenarios", "random:0:1"]):
        rc, err = _cli(capsys, "train", "--out", str(out), "--episodes", "2", "--quiet", *bad)
        assert rc == 2 and err.count("\n") == 1
        assert not out.exists()
    assert main(["train", "--out", str(out), "--episodes", "2", "--quiet"]) == 0


def test_adversary_train_checks_ego_before_writing(tmp_path, capsys):
    rc, err = _cli(capsys, "adversary", "train", "--out", str(tmp_path / "o"), "--ego", str(tmp_path / "nope"), "--quiet")
    assert rc == 2 and err.count("\n") == 1 and "unknown policy" in err
    assert not (tmp_path / "o").exists()


def test_eval_of_an_unloadable_policy_writes_nothing(tmp_path, capsys):
    out = tmp_path / "e.json"
    rc, err = _cli(capsys, "eval", "--policy", str(tmp_path / "nope"), "--out", str(out), "--no-oracle", "--quiet")
    assert rc == 2 and err.count("\n") == 1
    assert not out.exists() and not out.with_suffix(".jsonl").exists()


def test_eval_plays_a_baseline_run_folder(tmp_path, capsys):
    """`aseq eval --policy DIR` of an 'aseq baselines train' run (baseline.json, no checkpoint.npz)."""
    run = tmp_path / "dqn"
    assert main(["baselines", "train", "--algo", "dqn", "--frames", "64", "--out", str(run), "--quiet"]) == 0
    capsys.readouterr()
    out = tmp_path / "e.json"
    assert main(["eval", "--policy", str(run), "--scenarios", "random:2:1", "--out", str(out), "--no-oracle",
                 "--quiet"]) == 0
    assert json.loads(out.read_text())["summary"]["episodes"] == 2


# -- bounded inputs, memory and disk failures as one line (issue 29) -----------------------------------

@pytest.mark.parametrize("argv", [["train", "--episodes", "2", "--quiet"],
                                  ["adversary", "train", "--quiet"],
                                  ["baselines", "train", "--algo", "dqn", "--frames", "8", "--quiet"]])
def test_a_special_config_file_is_refused_unread_in_one_line(tmp_path, capsys, argv):
    """``aseq train --config /dev/zero`` read until the memory ran out (29 s, MemoryError)."""
    import os
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)  # reading it would block for ever: it is never opened
    for special, kind in ((str(fifo), "a FIFO (named pipe)"), ("/dev/zero", "a character device")):
        rc, err = _cli(capsys, *argv, "--out", str(tmp_path / "out"), "--config", special)
        assert rc == 2 and err.count("\n") == 1, err
        assert f"config file '{special}' is {kind}, not a regular file" in err
    assert not (tmp_path / "out").exists()


def test_a_config_file_that_repeats_a_key_names_the_key_and_the_file(tmp_path, capsys):
    cfg = tmp_path / "dup.json"
    cfg.write_text('{"qlearning": {"episodes": 5, "episodes": 6}}')
    rc, err = _cli(capsys, "train", "--out", str(tmp_path / "o"), "--config", str(cfg), "--quiet")
    assert rc == 2 and err.count("\n") == 1 and "dup.json" in err and "duplicate key 'episodes'" in err


def test_a_run_config_with_a_wrong_seed_is_an_error_and_a_differing_one_a_warning(tmp_path, capsys):
    from agents.aseq_agent import AgentConfig
    cfg = tmp_path / "config.json"
    cfg.write_text(json.dumps({"agent": {}, "seed": "zero"}))
    rc, err = _cli(capsys, "train", "--out", str(tmp_path / "o"), "--config", str(cfg), "--quiet")
    assert rc == 2 and err.count("\n") == 1 and "run config field 'seed' must be a non-negative integer" in err
    agent = AgentConfig(ablation="B").to_dict()
    agent["qlearning"].update(episodes=1, validate_every=0)
    agent["suite"]["n"] = 2
    cfg.write_text(json.dumps({"agent": agent, "seed": 5}))
    rc, err = _cli(capsys, "train", "--out", str(tmp_path / "o"), "--config", str(cfg), "--quiet", "--seed", "1")
    assert rc == 0 and "warning: the config file's seed (5)" in err and "--seed 1" in err


def test_an_inert_config_field_is_a_one_line_error_naming_it(tmp_path, capsys):
    """``time_edges_s = []`` and 100,000 edges both trained the default table (the margin scheme
    does not read them)."""
    cfg = tmp_path / "c.json"
    for edges, needle in (([], "time_edges_s must have at least one edge"),
                          (list(range(100_000)), "time_edges_s must have at most 256 entries"),
                          ([1.0, 2.0], "time_edges_s has no effect with scheme = 'margins'")):
        cfg.write_text(json.dumps({"discretisation": {"time_edges_s": edges}}))
        rc, err = _cli(capsys, "train", "--out", str(tmp_path / "o"), "--config", str(cfg), "--quiet")
        assert rc == 2 and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "o").exists()


def test_an_absurd_network_size_is_refused_before_any_allocation(tmp_path, capsys):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"base": {"hidden_units": 100_000_000}}))
    rc, err = _cli(capsys, "baselines", "train", "--algo", "ppo", "--out", str(tmp_path / "o"), "--config", str(cfg),
                   "--quiet")
    assert rc == 2 and err.count("\n") == 1 and "hidden_units must be <= 4096" in err


def test_memory_running_out_is_one_line_naming_where(tmp_path, capsys, monkeypatch):
    import agents.aseq

    def no_memory(self, *args, **kwargs):
        raise MemoryError()
    monkeypatch.setattr(agents.aseq.QTable, "__init__", no_memory)
    rc, err = _cli(capsys, "train", "--out", str(tmp_path / "o"), "--episodes", "1", "--ablation", "B", "--quiet")
    assert rc == 2 and err.count("\n") == 1
    assert "aseq train: error: out of memory in agents.aseq_agent.Learner.__init__ (MemoryError)" in err


@pytest.mark.parametrize("message,rc,needle", [
    ("[enforce fail at alloc_cpu.cpp:83] DefaultCPUAllocator: can't allocate memory: you tried to allocate "
     "40000000000 bytes. Error code 12 (Cannot allocate memory)", 2, "error: out of memory"),
    ("something else broke", 3, "internal error: RuntimeError: something else broke"),
])
def test_an_allocators_runtime_error_is_out_of_memory_and_others_stay_internal(capsys, monkeypatch, message, rc,
                                                                                needle):
    import aseq_marl.cli as cli

    def failing(args):
        raise RuntimeError(message)
    monkeypatch.setattr(cli, "_cmd_config", failing)
    got, err = _cli(capsys, "config")
    assert got == rc and err.count("\n") == 1 and needle in err


def test_a_full_disk_is_one_line_naming_the_file_and_leaves_nothing_half_written(tmp_path, capsys, monkeypatch):
    import errno
    import os

    import aseq_marl.model.files as files
    real = os.fdopen

    class Full:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, name):
            return getattr(self.f, name)
    monkeypatch.setattr(files.os, "fdopen", lambda fd, *a, **k: Full(real(fd, *a, **k)))
    out = tmp_path / "s.toml"
    rc, err = _cli(capsys, "scenarios", "--n", "3", "--out", str(out))
    assert rc == 2 and err.count("\n") == 1
    assert f"aseq scenarios: error: No space left on device ({out})" in err
    assert list(tmp_path.iterdir()) == []


def test_a_recording_that_rerun_fails_to_write_is_one_line_and_leaves_no_file(tmp_path, capsys, monkeypatch):
    """``aseq eval --record`` on a full disk ended in 'internal error: RuntimeError: Failed to encode LogMsg'."""
    from aseq_marl.recording import writer

    def full(self):
        raise RuntimeError("Failed to encode LogMsg: No space left on device (os error 28)")
    monkeypatch.setattr(writer.EpisodeWriter, "write", full)
    rec = tmp_path / "rrd"
    rc, err = _cli(capsys, "eval", "--policy", "yielding", "--scenarios", "paper", "--out", str(tmp_path / "e.json"),
                   "--record", str(rec), "--no-oracle", "--quiet")
    assert rc == 2 and err.count("\n") == 1, err
    assert "cannot write recording" in err and "case_a.rrd" in err and "Failed to encode LogMsg" in err
    assert "internal error" not in err
    assert not rec.exists() or [p.name for p in rec.iterdir() if p.suffix in (".rrd", ".tmp")] == []
