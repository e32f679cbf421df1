"""Outputs never destroy inputs (issue 29): every file a command writes is checked before any work
(aseq_marl.outputs), and a refused command writes nothing."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest

from aseq_marl.cli import main
from aseq_marl.model.files import OutputPathError, atomic_write_text, create_stream, special_kind

FIFO = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs")


def _cli(capsys, *argv):
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        rc = exc.code
    return rc, capsys.readouterr().err


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _tree(folder: Path) -> dict[str, str]:
    """Every entry under ``folder`` -> its content's hash (or what it is): to show nothing changed."""
    out = {}
    for p in sorted(folder.rglob("*")):
        kind = special_kind(p)
        out[str(p.relative_to(folder))] = kind if kind else _sha(p)
    return out


@pytest.fixture(scope="module")
def aseq_run(tmp_path_factory):
    """A finished tiny 'aseq train' run (case A, 3 episodes)."""
    run = tmp_path_factory.mktemp("aseq") / "run"
    assert main(["train", "--out", str(run), "--ablation", "A", "--episodes", "3", "--quiet"]) == 0
    return run


@pytest.fixture(scope="module")
def dqn_run(tmp_path_factory):
    """A tiny 'aseq baselines train' DQN run (64 frames)."""
    run = tmp_path_factory.mktemp("dqn") / "run"
    assert main(["baselines", "train", "--algo", "dqn", "--frames", "64", "--out", str(run), "--quiet"]) == 0
    return run


@pytest.fixture
def run_copy(aseq_run, tmp_path):
    return Path(shutil.copytree(aseq_run, tmp_path / "run"))


# ---------------------------------------------------------------- a run's own files

@pytest.mark.parametrize("name", ["checkpoint.npz", "train_summary.json", "config.json", "checkpoint_last.npz"])
@pytest.mark.parametrize("force", [False, True])
def test_eval_out_onto_a_runs_own_file_is_refused_and_the_run_unchanged(run_copy, capsys, name, force):
    before = _tree(run_copy)
    rc, err = _cli(capsys, "eval", "--policy", run_copy, "--scenarios", "paper", "--no-oracle", "--quiet",
                   "--out", run_copy / name, *(["--force"] if force else []))
    assert rc == 2 and err.count("\n") == 1
    assert "--out" in err and name in err and "a file of the run" in err
    assert _tree(run_copy) == before  # the checkpoint's hash (and every other file's) unchanged
    assert main(["eval", "--policy", str(run_copy), "--scenarios", "paper", "--no-oracle", "--quiet",
                 "--out", str(run_copy.parent / "e.json")]) == 0  # the run still plays


def test_an_unfinished_runs_missing_summary_is_refused_too(run_copy, capsys):
    """train_summary.json written by another command would mark an unfinished run finished."""
    (run_copy / "train_summary.json").unlink()
    rc, err = _cli(capsys, "scenarios", "--n", "2", "--out", run_copy / "train_summary.json")
    assert rc == 2 and "a file of the run" in err
    assert not (run_copy / "train_summary.json").exists()


@pytest.mark.parametrize("name", ["policy.pt", "baseline.json", "state.pt"])
def test_outputs_onto_a_baseline_runs_files_are_refused(dqn_run, capsys, name):
    before = _tree(dqn_run)
    rc, err = _cli(capsys, "scenarios", "--n", "2", "--force", "--out", dqn_run / name)
    assert rc == 2 and err.count("\n") == 1 and name in err
    assert _tree(dqn_run) == before


def test_an_existing_checkpoint_or_recording_is_never_replaced(tmp_path, capsys, aseq_run):
    for name in ("table.npz", "weights.pt", "episode.rrd", "layout.rbl"):
        f = tmp_path / name
        shutil.copy(aseq_run / "checkpoint.npz", f)
        digest = _sha(f)
        rc, err = _cli(capsys, "scenarios", "--n", "2", "--force", "--out", f)
        assert rc == 2 and err.count("\n") == 1 and "even with --force" in err and name in err
        assert _sha(f) == digest


def test_an_output_that_is_an_input_is_refused(tmp_path, capsys):
    suite = tmp_path / "suite.toml"
    assert main(["scenarios", "--n", "2", "--out", str(suite)]) == 0
    digest = _sha(suite)
    rc, err = _cli(capsys, "eval", "--policy", "brake", "--scenarios", suite, "--no-oracle", "--force",
                   "--out", suite)
    assert rc == 2 and err.count("\n") == 1 and "input --scenarios" in err
    assert _sha(suite) == digest and not (tmp_path / "suite.jsonl").exists()


# ---------------------------------------------------------------- existing files and --force

def test_an_existing_output_needs_force(tmp_path, capsys):
    out = tmp_path / "e.json"
    out.write_text("mine")
    rc, err = _cli(capsys, "eval", "--policy", "brake", "--scenarios", "paper", "--no-oracle", "--out", out)
    assert rc == 2 and err.count("\n") == 1 and "already exists" in err and "--force" in err
    assert out.read_text() == "mine" and not (tmp_path / "e.jsonl").exists()
    assert main(["eval", "--policy", "brake", "--scenarios", "paper", "--no-oracle", "--force", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["summary"]["episodes"] == 5


def test_an_existing_sidecar_needs_force_and_is_replaced_not_truncated(tmp_path, capsys):
    out, lines = tmp_path / "e.json", tmp_path / "e.jsonl"
    lines.write_text("earlier episodes\n")
    os.link(lines, tmp_path / "kept.jsonl")  # the same file under another name
    rc, err = _cli(capsys, "eval", "--policy", "brake", "--scenarios", "paper", "--no-oracle", "--out", out)
    assert rc == 2 and "episode lines" in err and "e.jsonl" in err and "already exists" in err
    assert lines.read_text() == "earlier episodes\n" and not out.exists()
    assert main(["eval", "--policy", "brake", "--scenarios", "paper", "--no-oracle", "--force", "--out", str(out)]) == 0
    assert len(lines.read_text().splitlines()) == 5
    assert (tmp_path / "kept.jsonl").read_text() == "earlier episodes\n"  # a new file, the old one not truncated


# ---------------------------------------------------------------- links and special files

def _eval(out):
    return ["eval", "--policy", "brake", "--scenarios", "paper", "--no-oracle", "--force", "--out", out]


def _scenarios(out):
    return ["scenarios", "--n", "2", "--force", "--out", out]


def _tom_fit(out):
    return ["tom", "fit", "--episodes", "2", "--force", "--out", out]


@FIFO
@pytest.mark.parametrize("argv", [_eval, _scenarios, _tom_fit], ids=["eval", "scenarios", "tom-fit"])
def test_a_fifo_is_refused_and_stays_a_fifo(tmp_path, capsys, argv):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    rc, err = _cli(capsys, *argv(fifo))
    assert rc == 2 and err.count("\n") == 1 and "FIFO" in err and "pipe" in err
    assert special_kind(fifo) == "a FIFO (named pipe)"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe"]


@pytest.mark.skipif(not os.path.exists("/dev/null"), reason="no /dev/null")
@pytest.mark.parametrize("argv", [_eval, _scenarios, _tom_fit], ids=["eval", "scenarios", "tom-fit"])
def test_a_device_is_refused(capsys, argv):
    rc, err = _cli(capsys, *argv("/dev/null"))
    assert rc == 2 and err.count("\n") == 1 and "character device" in err and "/dev/null" in err
    assert special_kind("/dev/null") == "a character device"


@pytest.mark.parametrize("argv", [_eval, _scenarios, _tom_fit], ids=["eval", "scenarios", "tom-fit"])
def test_a_symlink_output_is_refused_and_its_target_unchanged(tmp_path, capsys, argv):
    target, link = tmp_path / "target.json", tmp_path / "link.json"
    target.write_text("precious")
    link.symlink_to(target)
    rc, err = _cli(capsys, *argv(link))
    assert rc == 2 and err.count("\n") == 1 and "symbolic link" in err and "link.json" in err
    assert link.is_symlink() and target.read_text() == "precious"


def test_a_symlink_sidecar_is_refused_and_its_target_unchanged(tmp_path, capsys):
    target = tmp_path / "elsewhere.txt"
    target.write_text("precious")
    (tmp_path / "e.jsonl").symlink_to(target)
    rc, err = _cli(capsys, *_eval(tmp_path / "e.json"))
    assert rc == 2 and err.count("\n") == 1 and "episode lines" in err and "symbolic link" in err
    assert target.read_text() == "precious" and not (tmp_path / "e.json").exists()


def test_the_record_folder_is_checked_before_any_work(tmp_path, capsys):
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "notes.txt").write_text("mine")
    rc, err = _cli(capsys, "eval", "--policy", "brake", "--scenarios", "paper", "--no-oracle",
                   "--out", tmp_path / "e.json", "--record", rec)
    assert rc == 2 and err.count("\n") == 1 and "--record" in err and "already holds files" in err
    assert not (tmp_path / "e.json").exists() and [p.name for p in rec.iterdir()] == ["notes.txt"]
    (rec / "case_a.rrd").symlink_to(tmp_path / "notes.txt")
    rc, err = _cli(capsys, "eval", "--policy", "brake", "--scenarios", "paper", "--no-oracle", "--force",
                   "--out", tmp_path / "e.json", "--record", rec)
    assert rc == 2 and "case_a.rrd" in err and "symbolic link" in err


def test_two_outputs_of_one_command_must_differ(tmp_path, capsys):
    """The fault table's rows go beside it with suffix .json: --out x.json would be both."""
    from aseq_marl import experiments_faults
    rc = experiments_faults.main(["--out", str(tmp_path / "t.json"), "--n", "1", "--no-baselines",
                                  "--policy", "brake=brake"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "each output needs a file of its own" in err
    assert list(tmp_path.iterdir()) == []


def test_compare_checks_the_files_it_writes(tmp_path, capsys, aseq_run):
    out = tmp_path / "cmp"
    out.mkdir()
    (out / "report.md").write_text("an earlier report")
    argv = ["compare", "--run", f"A={aseq_run}", "--n-malicious", "1", "--n-other", "1", "--quiet", "--out", out]
    rc, err = _cli(capsys, *argv)
    assert rc == 2 and err.count("\n") == 1 and "report.md" in err and "already exists" in err
    (out / "results.json").symlink_to(tmp_path / "elsewhere.json")
    rc, err = _cli(capsys, *argv, "--force")
    assert rc == 2 and "results.json" in err and "symbolic link" in err
    assert sorted(p.name for p in out.iterdir()) == ["report.md", "results.json"]
    assert (out / "report.md").read_text() == "an earlier report"


def test_generalize_needs_a_new_or_empty_folder(tmp_path, capsys):
    (tmp_path / "old.txt").write_text("x")
    rc, err = _cli(capsys, "generalize", "--out", tmp_path, "--episodes", "1", "--quiet")
    assert rc == 2 and err.count("\n") == 1 and "already holds files" in err
    assert [p.name for p in tmp_path.iterdir()] == ["old.txt"]


# ---------------------------------------------------------------- run folders of two kinds

def test_baselines_train_refuses_an_existing_run_folder(dqn_run, aseq_run, capsys):
    for run in (dqn_run, aseq_run):
        before = _tree(run)
        rc, err = _cli(capsys, "baselines", "train", "--algo", "dqn", "--frames", "64", "--quiet", "--out", run)
        assert rc == 2 and err.count("\n") == 1 and "already holds files" in err and "--force" in err
        assert _tree(run) == before


def test_baselines_train_force_into_an_aseq_run_leaves_only_the_baseline(run_copy, capsys):
    from agents.baselines.common import GreedyPolicy
    from aseq_marl.experiments import make_policy
    from envs.intersection import IntersectionEnv
    assert main(["baselines", "train", "--algo", "dqn", "--frames", "64", "--quiet", "--force",
                 "--out", str(run_copy)]) == 0
    names = {p.name for p in run_copy.iterdir()}
    assert not names & {"checkpoint.npz", "checkpoint_last.npz", "config.json", "learning_curve.csv"}
    assert isinstance(make_policy(str(run_copy), IntersectionEnv()), GreedyPolicy)


def test_train_force_into_a_baseline_run_leaves_only_the_aseq_run(dqn_run, tmp_path, capsys):
    from agents.aseq_agent import ASEQPolicy
    from aseq_marl.experiments import make_policy
    from envs.intersection import IntersectionEnv
    run = Path(shutil.copytree(dqn_run, tmp_path / "run"))
    assert main(["train", "--out", str(run), "--ablation", "A", "--episodes", "2", "--quiet", "--force"]) == 0
    assert not {p.name for p in run.iterdir()} & {"baseline.json", "policy.pt", "state.pt", "log"}
    assert isinstance(make_policy(str(run), IntersectionEnv()), ASEQPolicy)


def test_a_folder_holding_two_kinds_of_run_is_ambiguous(dqn_run, aseq_run, tmp_path, capsys):
    both = Path(shutil.copytree(dqn_run, tmp_path / "both"))
    shutil.copy(aseq_run / "checkpoint.npz", both / "checkpoint.npz")
    rc, err = _cli(capsys, "eval", "--policy", both, "--scenarios", "paper", "--no-oracle", "--out", tmp_path / "e.json")
    assert rc == 2 and err.count("\n") == 1 and "baseline.json" in err and "checkpoint.npz" in err
    assert not (tmp_path / "e.json").exists()


# ---------------------------------------------------------------- --policy NAME that is also a path

def test_a_builtin_policy_name_that_is_also_a_folder_is_an_error(run_copy, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_copy.rename(tmp_path / "yielding")
    rc, err = _cli(capsys, "eval", "--policy", "yielding", "--scenarios", "paper", "--no-oracle", "--out", "e.json")
    assert rc == 2 and err.count("\n") == 1
    assert "built-in policy 'yielding'" in err and str(tmp_path / "yielding") in err and "./yielding" in err
    assert not (tmp_path / "e.json").exists()
    assert main(["eval", "--policy", "./yielding", "--scenarios", "paper", "--no-oracle", "--out", "e.json"]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["policy"] == "./yielding"


# ---------------------------------------------------------------- the writers themselves

@FIFO
def test_the_atomic_writer_never_replaces_a_fifo_or_a_link(tmp_path):
    fifo, link = tmp_path / "pipe", tmp_path / "link"
    os.mkfifo(fifo)
    link.symlink_to(tmp_path / "target")
    for path in (fifo, link):
        with pytest.raises(OutputPathError, match="not a regular file"):
            atomic_write_text(path, "x")
        with pytest.raises(OutputPathError, match="not a regular file"):
            create_stream(path)
    assert special_kind(fifo) == "a FIFO (named pipe)" and link.is_symlink() and not (tmp_path / "target").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "pipe"]  # no temporaries left


def test_create_stream_makes_a_new_file(tmp_path):
    f = tmp_path / "lines.jsonl"
    f.write_text("old\n")
    os.link(f, tmp_path / "other")
    with create_stream(f) as out:
        out.write("new\n")
    assert f.read_text() == "new\n" and (tmp_path / "other").read_text() == "old\n"
