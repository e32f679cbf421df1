"""Crash safety of training runs (issue 12): periodic atomic checkpoints, exact resume,
corrupt and tampered checkpoints, output folders checked before work, one-line CLI errors."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agents.aseq import CheckpointError, load_checkpoint, save_checkpoint
from agents.aseq_agent import AgentConfig
from aseq_marl.cli import main
from aseq_marl.runs import RunError, RunState, check_out_path, environment_info, prepare_out_dir
from aseq_marl.training import train
from envs.scenarios import load_scenarios

ROOT = Path(__file__).resolve().parents[2]
TINY = {"ablation": "A", "suite": {"n": 4},
        "qlearning": {"validate_every": 10, "validation_scenarios": 2, "alpha_schedule": "visits"}}


def tiny_cfg(episodes: int) -> AgentConfig:
    cfg = AgentConfig.from_dict(TINY)
    return cfg.replace(qlearning=cfg.qlearning.replace(episodes=episodes))


def curve_rows(run: Path) -> list[dict]:
    with open(run / "learning_curve.csv") as f:
        return list(csv.DictReader(f))


def same_run(a: Path, b: Path) -> None:
    """Two run folders hold the same results (the tables, the curve, the selection)."""
    for name in ("checkpoint.npz", "checkpoint_last.npz"):
        qa, ma = load_checkpoint(a / name)
        qb, mb = load_checkpoint(b / name)
        assert np.array_equal(qa, qb), name
        assert ma.get("selected_episode") == mb.get("selected_episode")
    assert curve_rows(a) == curve_rows(b)
    sa, sb = (json.loads((d / "train_summary.json").read_text()) for d in (a, b))
    for key in ("episodes", "selected_episode", "validation_score", "validations"):
        assert sa[key] == sb[key], key


class Crash(RuntimeError):
    pass


def crash_at(episode: int):
    def hook(ep, learner):
        if ep + 1 == episode:
            raise Crash(f"simulated crash after episode {episode}")
    return hook


# -- in-process: resume equals an uninterrupted run ---------------------------------------------

def test_resume_after_a_crash_equals_an_uninterrupted_run(tmp_path):
    sc = load_scenarios("paper")
    cfg = tiny_cfg(30)
    full = train(cfg, seed=3, out_dir=tmp_path / "full", progress=False, scenarios=sc)
    with pytest.raises(Crash):
        train(cfg, seed=3, out_dir=tmp_path / "cut", progress=False, scenarios=sc, checkpoint_every=7,
              on_episode=crash_at(26))
    state, _ = RunState.load(tmp_path / "cut" / "checkpoint_last.npz", 30)
    assert state.episodes_done == 21  # the last multiple of 7 before the crash: < 7 episodes lost
    assert len(state.curve) == 21 and state.exact
    assert not (tmp_path / "cut" / "train_summary.json").exists()
    res = train(cfg, seed=3, out_dir=tmp_path / "cut", progress=False, scenarios=sc, checkpoint_every=7,
                resume=tmp_path / "cut" / "checkpoint_last.npz")
    assert [c["episode"] for c in res.curve] == list(range(30))  # the curve holds every episode
    assert res.curve == full.curve
    assert np.array_equal(res.q, full.q) and np.array_equal(res.last_q, full.last_q)
    assert res.selected_episode == full.selected_episode and res.validations == full.validations
    same_run(tmp_path / "full", tmp_path / "cut")
    assert not list((tmp_path / "cut").glob("*.tmp"))


def test_resume_from_the_run_folder_itself(tmp_path):
    sc = load_scenarios("paper")[:2]
    cfg = tiny_cfg(12)
    with pytest.raises(Crash):
        train(cfg, seed=0, out_dir=tmp_path / "r", progress=False, scenarios=sc, checkpoint_every=5,
              on_episode=crash_at(8))
    res = train(cfg, seed=0, out_dir=tmp_path / "r", progress=False, scenarios=sc, resume=tmp_path / "r")
    assert len(res.curve) == 12


def test_a_killed_runs_folder_is_usable_by_eval(tmp_path, capsys):
    sc = load_scenarios("paper")[:1]
    with pytest.raises(Crash):
        train(tiny_cfg(12), seed=0, out_dir=tmp_path / "r", progress=False, scenarios=sc, checkpoint_every=5,
              on_episode=crash_at(7))
    rc = main(["eval", "--policy", str(tmp_path / "r"), "--scenarios", "paper", "--no-oracle",
               "--out", str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert rc == 0 and "unfinished run" in err and "after 5 of 12 episodes" in err
    assert json.loads((tmp_path / "e.json").read_text())["summary"]


def test_eval_of_a_folder_without_a_checkpoint_says_so(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    rc = main(["eval", "--policy", str(tmp_path / "empty"), "--no-oracle", "--out", str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "without checkpoint.npz" in err and err.count("\n") == 1
    assert not (tmp_path / "e.json").exists()


def test_resuming_a_finished_run_says_so_and_writes_nothing(tmp_path):
    sc = load_scenarios("paper")[:1]
    cfg = tiny_cfg(5)
    train(cfg, seed=0, out_dir=tmp_path / "r", progress=False, scenarios=sc)
    before = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "r").iterdir()}
    with pytest.raises(RunError, match=r"is finished: 5 of 5 episodes done; pass a larger --episodes"):
        train(cfg, seed=0, out_dir=tmp_path / "r", progress=False, scenarios=sc,
              resume=tmp_path / "r" / "checkpoint_last.npz")
    with pytest.raises(RunError, match="finished"):
        train(cfg, seed=0, out_dir=tmp_path / "new", progress=False, scenarios=sc, resume=tmp_path / "r")
    assert not (tmp_path / "new").exists()
    assert before == {p.name: p.stat().st_mtime_ns for p in (tmp_path / "r").iterdir()}


def test_config_json_records_versions_and_platform(tmp_path):
    train(tiny_cfg(2), seed=0, out_dir=tmp_path / "r", progress=False, scenarios=load_scenarios("paper")[:1])
    env = json.loads((tmp_path / "r" / "config.json").read_text())["environment"]
    assert env["python"] == sys.version.split()[0]
    assert env["libraries"]["numpy"] == np.__version__
    assert env["platform"] and env["cpu_count"] >= 1
    assert environment_info()["libraries"].keys() == env["libraries"].keys()


# -- corrupt and tampered checkpoints -------------------------------------------------------------

@pytest.fixture(scope="module")
def state_checkpoint(tmp_path_factory):
    d = tmp_path_factory.mktemp("ck")
    with pytest.raises(Crash):
        train(tiny_cfg(12), seed=0, out_dir=d / "r", progress=False, scenarios=load_scenarios("paper")[:1],
              checkpoint_every=4, on_episode=crash_at(9))
    return d / "r" / "checkpoint_last.npz"


def test_truncated_checkpoint_is_rejected(state_checkpoint, tmp_path):
    data = state_checkpoint.read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 100):
        p = tmp_path / f"t{cut}.npz"
        p.write_bytes(data[:cut])
        with pytest.raises(CheckpointError, match="corrupt|checksum"):
            RunState.load(p, 12)


def test_bit_flips_are_rejected(state_checkpoint, tmp_path):
    data = bytearray(state_checkpoint.read_bytes())
    rng = np.random.default_rng(0)
    for i, pos in enumerate(rng.integers(0, len(data), 12)):
        flipped = bytearray(data)
        flipped[pos] ^= 1 << int(rng.integers(8))
        p = tmp_path / f"f{i}.npz"
        p.write_bytes(bytes(flipped))
        with pytest.raises(CheckpointError):
            RunState.load(p, 12)


def _rewrite(src: Path, dst: Path, change, *, rechecksum: bool) -> Path:
    """Edit a checkpoint's metadata; with ``rechecksum`` as a careful tamperer would."""
    q, meta, arrays = load_checkpoint(src, arrays=True)
    change(meta)
    if rechecksum:
        keep = {k: v for k, v in meta.items() if k not in ("format", "version", "shape", "arrays", "sha256")}
        return save_checkpoint(dst, q, keep, arrays=arrays)
    np.savez(dst, q=q, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    return dst


@pytest.mark.parametrize("value", [-1, [4], 2.7, "4", True, None])
def test_tampered_episodes_done_is_rejected(state_checkpoint, tmp_path, value):
    def change(meta):
        meta["episodes_done"] = value
    p = _rewrite(state_checkpoint, tmp_path / "a.npz", change, rechecksum=False)
    with pytest.raises(CheckpointError, match="checksum"):
        RunState.load(p, 12)
    p = _rewrite(state_checkpoint, tmp_path / "b.npz", change, rechecksum=True)
    with pytest.raises(CheckpointError, match="episodes_done|run state"):
        RunState.load(p, 12)


def test_episodes_done_must_match_the_stored_curve(state_checkpoint, tmp_path):
    def change(meta):
        meta["episodes_done"] = 6
        meta["run_state"]["episodes_done"] = 6
    p = _rewrite(state_checkpoint, tmp_path / "c.npz", change, rechecksum=True)
    with pytest.raises(CheckpointError, match="learning curve does not hold 6 episodes"):
        RunState.load(p, 12)


def test_checkpoints_are_never_unpickled(tmp_path):
    p = tmp_path / "evil.npz"
    meta = {"format": "aseq-qtable", "version": 2}
    np.savez(p, q=np.zeros((1, 1)), meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
             visits=np.array([object()], dtype=object))
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(p)


# -- output folders --------------------------------------------------------------------------------

def test_existing_folder_with_files_needs_resume_or_force(tmp_path):
    run = tmp_path / "r"
    run.mkdir()
    (run / "notes.txt").write_text("mine")
    with pytest.raises(RunError, match="already holds files; pass --resume"):
        prepare_out_dir(run)
    (run / "learning_curve.csv").write_text("old")
    (run / "checkpoint.npz.abc.tmp").write_text("stale")
    prepare_out_dir(run, force=True)
    assert sorted(p.name for p in run.iterdir()) == ["notes.txt"]  # old run files gone, the user's kept


def test_stale_temporaries_are_removed_on_resume(tmp_path):
    run = tmp_path / "r"
    run.mkdir()
    for name in ("checkpoint_last.npzq1w2e3.tmp", "config.jsonzz.tmp", "learning_curve.png.part.tmp"):
        (run / name).write_bytes(b"half")
    (run / "other.tmp").write_text("not ours")
    prepare_out_dir(run, resume=True)
    assert sorted(p.name for p in run.iterdir()) == ["other.tmp"]


@pytest.mark.parametrize("make", ["empty", "file", "parent_file"])
def test_bad_out_paths(tmp_path, make):
    (tmp_path / "f").write_text("x")
    out = {"empty": "", "file": str(tmp_path / "f"), "parent_file": str(tmp_path / "f" / "run")}[make]
    with pytest.raises(RunError, match="must not be empty|not a folder|is a file"):
        check_out_path(out)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_parent(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(RunError, match="cannot write"):
            check_out_path(ro / "run")
    finally:
        ro.chmod(0o755)


def test_files_are_written_with_the_usual_mode(tmp_path):
    train(tiny_cfg(2), seed=0, out_dir=tmp_path / "r", progress=False, scenarios=load_scenarios("paper")[:1])
    mask = os.umask(0)
    os.umask(mask)
    for f in (tmp_path / "r").iterdir():
        assert f.stat().st_mode & 0o777 == 0o666 & ~mask, f.name


# -- the CLI: one line, non-zero exit, before any work ------------------------------------------

def _cli(capsys, *argv):
    try:
        rc = main(list(argv))
    except SystemExit as exc:  # argparse
        rc = exc.code
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize("episodes", ["0", "-3", "2.5", "many"])
def test_cli_rejects_bad_episode_counts(tmp_path, capsys, episodes):
    rc, err = _cli(capsys, "train", "--out", str(tmp_path / "r"), "--episodes", episodes, "--quiet")
    assert rc == 2 and "--episodes" in err and err.count("\n") == 1
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("text,match", [("null", "must hold a JSON object"), ("[1, 2]", "must hold a JSON object"),
                                        ("3", "must hold a JSON object"), ("{nope", "not valid JSON"),
                                        ('{"qlearning": {"init_q": Infinity}}', "init_q must not be infinities"),
                                        ('{"reward": {"collision_penalty": -1e308}}', "collision_penalty must be >= -1000000"),
                                        ('{"qlearning": null}', "qlearning must be a table"),
                                        ('{"env": {"world": {"ego": {"actions": {"step": 1e-9}}}}}', "more than the 64"),
                                        ('{"suite": {"target_speed_min_mps": 18, "target_speed_max_mps": 10}}',
                                         "target_speed_min_mps .* must not exceed SuiteConfig.target_speed_max_mps"),
                                        ('{"suite": {"n": 1000000000}}', "n must be <= 100000")])
def test_cli_rejects_bad_config_files(tmp_path, capsys, text, match):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(text)
    rc, err = _cli(capsys, "train", "--out", str(tmp_path / "r"), "--config", str(cfg), "--episodes", "2", "--quiet")
    assert rc == 2 and err.count("\n") == 1 and re.search(match, err), err
    assert not (tmp_path / "r").exists()


def test_cli_os_errors_are_one_line(tmp_path, capsys):
    rc, err = _cli(capsys, "train", "--out", str(tmp_path / "r"), "--config", str(tmp_path / "missing.json"))
    assert rc == 2 and err.count("\n") == 1 and "missing.json" in err
    (tmp_path / "f").write_text("x")
    rc, err = _cli(capsys, "train", "--out", str(tmp_path / "f" / "r"), "--episodes", "2", "--quiet")
    assert rc == 2 and err.count("\n") == 1 and "is a file" in err
    rc, err = _cli(capsys, "train", "--out", "", "--episodes", "2", "--quiet")
    assert rc == 2 and "must not be empty" in err
    rc, err = _cli(capsys, "eval", "--policy", "constant", "--out", str(tmp_path), "--no-oracle")
    assert rc == 2 and "is a folder" in err


def test_cli_refuses_an_existing_run_folder(tmp_path, capsys):
    train(tiny_cfg(2), seed=0, out_dir=tmp_path / "r", progress=False, scenarios=load_scenarios("paper")[:1])
    rc, err = _cli(capsys, "train", "--out", str(tmp_path / "r"), "--episodes", "2", "--quiet")
    assert rc == 2 and "already holds files" in err and err.count("\n") == 1


# -- a real SIGKILL ---------------------------------------------------------------------------------

def _train_cmd(out: Path, cfg: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "aseq_marl.cli", "train", "--out", str(out), "--config", str(cfg),
            "--episodes", "60", "--seed", "2", "--checkpoint-every", "10", *extra]


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_sigkill_mid_run_then_resume_equals_an_uninterrupted_run(tmp_path):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps(TINY))
    train(tiny_cfg(60), seed=2, out_dir=tmp_path / "full", progress=False)  # what the CLI runs, uninterrupted
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "w") as err:
        proc = subprocess.Popen(_train_cmd(tmp_path / "cut", cfg), env=_env(), stderr=err, stdout=subprocess.DEVNULL)
        last = tmp_path / "cut" / "checkpoint_last.npz"
        deadline = time.monotonic() + 240
        done = 0
        while time.monotonic() < deadline and proc.poll() is None:
            if last.is_file():
                try:
                    done = load_checkpoint(last)[1]["episodes_done"]
                except CheckpointError:
                    done = 0
                if done >= 20:
                    break
            time.sleep(0.02)
        assert proc.poll() is None, "training finished before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    seen = [int(m) for m in re.findall(r"(\d+)/60", err_path.read_text())]
    state, _ = RunState.load(last, 60)
    # at most one interval lost: the checkpoint is within 10 episodes of the progress last shown
    assert 20 <= state.episodes_done < 60 and max(seen, default=0) - state.episodes_done < 10
    assert not (tmp_path / "cut" / "train_summary.json").exists()
    subprocess.run(_train_cmd(tmp_path / "cut", cfg, "--quiet", "--resume", str(last)), check=True, env=_env(),
                   capture_output=True, timeout=300)
    same_run(tmp_path / "full", tmp_path / "cut")
    assert len(curve_rows(tmp_path / "cut")) == 60
    assert not list((tmp_path / "cut").glob("*.tmp"))


def test_a_non_finite_table_is_never_written(tmp_path):
    q = np.zeros((2, 3))
    q[1, 2] = np.nan
    with pytest.raises(CheckpointError, match="non-finite"):
        save_checkpoint(tmp_path / "c.npz", q, {})
    assert list(tmp_path.iterdir()) == []
