"""Resume at every batch size, stops on SIGINT / SIGTERM, one writer per folder, and resumes
that keep the run's own settings (issue 29; the one-at-a-time crash cases are in
test_crash_safety.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agents.aseq import load_checkpoint
from aseq_marl.cli import main
from aseq_marl.runs import LOCK_NAME, RunError, RunLock, RunState, TrainingInterrupted, config_changes
from aseq_marl.training import train
from tests.aseq_marl.test_crash_safety import Crash, crash_at, same_run, tiny_cfg

ROOT = Path(__file__).resolve().parents[2]


def batched_cfg(episodes: int):
    cfg = tiny_cfg(episodes)
    return cfg.replace(qlearning=cfg.qlearning.replace(validate_every=50))


def signal_at(episode: int, signum: int):
    """An on_episode hook that sends this process ``signum`` when ``episode`` ends."""
    def hook(ep, learner):
        if ep + 1 == episode:
            os.kill(os.getpid(), signum)
    return hook


# -- lockstep batches: a checkpoint is a barrier --------------------------------------------------

def test_a_batched_run_resumes_after_a_crash_to_the_uninterrupted_table(tmp_path):
    cfg = batched_cfg(200)
    assert cfg.qlearning.training_batch_size == 2
    seen = []

    def every_checkpoint_loads(ep, learner):  # refused before barriers: the curve had episodes in flight
        p = tmp_path / "full" / "checkpoint_last.npz"
        if p.exists() and load_checkpoint(p)[1]["episodes_done"] not in seen:
            seen.append(RunState.load(p, 200)[0].episodes_done)
    full = train(cfg, seed=1, out_dir=tmp_path / "full", progress=False, checkpoint_every=25,
                 on_episode=every_checkpoint_loads)
    assert seen == [25, 50, 75, 100, 125, 150, 175]
    with pytest.raises(Crash):
        train(cfg, seed=1, out_dir=tmp_path / "cut", progress=False, checkpoint_every=25, on_episode=crash_at(110))
    state, meta = RunState.load(tmp_path / "cut", 200)
    assert state.episodes_done == 100 and state.exact and meta["checkpoint_every"] == 25
    res = train(cfg, seed=1, out_dir=tmp_path / "cut", progress=False, resume=tmp_path / "cut")
    assert np.array_equal(res.last_q, full.last_q) and np.array_equal(res.q, full.q)
    assert res.curve == full.curve and res.validations == full.validations
    same_run(tmp_path / "full", tmp_path / "cut")


# -- SIGINT / SIGTERM: stop at the next checkpoint ------------------------------------------------

@pytest.fixture
def handled():
    """SIGINT and SIGTERM at Python's defaults for the test (a CI shell may have SIGINT ignored)."""
    old = {s: signal.signal(s, h) for s, h in ((signal.SIGINT, signal.default_int_handler),
                                               (signal.SIGTERM, signal.SIG_DFL))}
    yield
    for s, h in old.items():
        signal.signal(s, h)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_a_one_at_a_time_run_after_its_episode(tmp_path, signum, handled):
    cfg = tiny_cfg(30)
    full = train(cfg, seed=2, out_dir=tmp_path / "full", progress=False)
    with pytest.raises(TrainingInterrupted, match=f"stopped by {signal.Signals(signum).name} after 11 of 30") as exc:
        train(cfg, seed=2, out_dir=tmp_path / "cut", progress=False, on_episode=signal_at(11, signum),
              stop_on_signal=True)
    assert exc.value.signum == signum
    assert RunState.load(tmp_path / "cut", 30)[0].episodes_done == 11
    assert not (tmp_path / "cut" / LOCK_NAME).exists()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    res = train(cfg, seed=2, out_dir=tmp_path / "cut", progress=False, resume=tmp_path / "cut")
    assert np.array_equal(res.last_q, full.last_q) and res.curve == full.curve


def test_a_signal_stops_a_batched_run_at_its_next_barrier(tmp_path, handled):
    cfg = batched_cfg(200)
    full = train(cfg, seed=3, out_dir=tmp_path / "full", progress=False, checkpoint_every=25)
    with pytest.raises(TrainingInterrupted, match="after 100 of 200"):
        train(cfg, seed=3, out_dir=tmp_path / "cut", progress=False, checkpoint_every=25,
              on_episode=signal_at(81, signal.SIGTERM), stop_on_signal=True)
    res = train(cfg, seed=3, out_dir=tmp_path / "cut", progress=False, resume=tmp_path / "cut")
    assert np.array_equal(res.last_q, full.last_q) and res.curve == full.curve


def test_a_signal_drains_a_batched_run_without_barriers(tmp_path, handled):
    cfg = batched_cfg(400)
    with pytest.raises(TrainingInterrupted) as exc:
        train(cfg, seed=0, out_dir=tmp_path / "r", progress=False, on_episode=signal_at(60, signal.SIGINT),
              stop_on_signal=True)
    state, _ = RunState.load(tmp_path / "r", 400)
    assert 60 <= state.episodes_done < 60 + 4 and state.exact  # the episodes in flight ended, no new one
    assert f"after {state.episodes_done} of 400" in str(exc.value)


def _wait_for_checkpoint(run: Path, at_least: int, proc, timeout: float = 240.0) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        assert proc.poll() is None, proc.stderr.read()
        try:
            done = load_checkpoint(run / "checkpoint_last.npz")[1]["episodes_done"]
        except Exception:
            done = -1
        if done >= at_least:
            return done
        time.sleep(0.05)
    raise AssertionError("no checkpoint in time")


def test_kill9_and_sigterm_of_a_default_batched_cli_run_resume_to_the_uninterrupted_table(tmp_path):
    """The CLI at its default batch rule (1 % of the budget in flight: B = 4 here) and checkpoint
    interval semantics: kill -9, resume, SIGTERM, resume to the end."""
    cfg = batched_cfg(400)
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.to_dict()))
    assert main(["train", "--out", str(tmp_path / "full"), "--config", str(tmp_path / "cfg.json"),
                 "--checkpoint-every", "50", "--quiet"]) == 0
    cut = tmp_path / "cut"
    cmd = [sys.executable, "-m", "aseq_marl.cli", "train", "--out", str(cut), "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen(cmd + ["--config", str(tmp_path / "cfg.json"), "--checkpoint-every", "50"], cwd=ROOT,
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_checkpoint(cut, 100, p)
    p.kill()
    p.wait()
    p = subprocess.Popen(cmd + ["--resume", str(cut)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    done = _wait_for_checkpoint(cut, 200, p)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    last = err.strip().splitlines()[-1]
    assert p.returncode == 128 + signal.SIGTERM, err
    stopped = int(last.split(" after ")[1].split(" of ")[0])
    assert last.startswith("aseq train: stopped by SIGTERM after") and stopped % 50 == 0 and stopped >= done
    assert "taking over the lock" in err  # the killed process's lock file
    r = subprocess.run(cmd + ["--resume", str(cut)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    same_run(tmp_path / "full", cut)


def test_an_ignored_signal_stays_ignored(tmp_path):
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as under nohup
    try:
        res = train(tiny_cfg(6), seed=0, out_dir=tmp_path / "r", progress=False, on_episode=signal_at(2, signal.SIGINT),
                    stop_on_signal=True)
        assert len(res.curve) == 6 and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, old)


# -- one writer per folder ------------------------------------------------------------------------

def test_a_live_writer_refuses_a_second_one_and_force_destroys_nothing(tmp_path):
    cfg = tiny_cfg(6)
    train(cfg, seed=0, out_dir=tmp_path / "r", progress=False)
    before = {f.name: f.read_bytes() for f in (tmp_path / "r").iterdir()}
    holder = RunLock(tmp_path / "r").acquire()  # another writer holds the folder
    try:
        for kw in ({"force": True}, {"resume": tmp_path / "r"}):
            with pytest.raises(RunError, match=f"in use by another writer \\(process {os.getpid()}\\)"):
                train(tiny_cfg(12) if "resume" in kw else cfg, seed=0, out_dir=tmp_path / "r", progress=False, **kw)
    finally:
        holder.release()
    assert before == {f.name: f.read_bytes() for f in (tmp_path / "r").iterdir()}


def test_two_cli_runs_into_one_folder_one_is_refused(tmp_path):
    cfg = batched_cfg(200)
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.to_dict()))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "aseq_marl.cli", "train", "--out", str(tmp_path / "r"), "--quiet", "--force",
           "--config", str(tmp_path / "cfg.json")]
    a = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not (tmp_path / "r" / LOCK_NAME).exists() and a.poll() is None and time.monotonic() - t0 < 120:
        time.sleep(0.02)
    b = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    a.communicate(timeout=300)
    assert a.returncode == 0
    assert b.returncode == 2 and "in use by another writer" in b.stderr and b.stderr.count("\n") == 1
    assert json.loads((tmp_path / "r" / "train_summary.json").read_text())["episodes"] == 200


def test_a_dead_writers_lock_is_taken_over_with_a_notice(tmp_path, capfd):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / LOCK_NAME).write_text(dead.stdout)
    train(tiny_cfg(4), seed=0, out_dir=tmp_path / "r", progress=False)
    err = capfd.readouterr().err
    assert f"taking over the lock of {str(tmp_path / 'r')!r} left by process {dead.stdout.strip()}" in err
    assert not (tmp_path / "r" / LOCK_NAME).exists()


# -- a resume keeps the run's own settings --------------------------------------------------------

@pytest.fixture
def killed_run(tmp_path):
    """A run of 12 episodes (checkpoints every 4, seed 5) stopped after episode 8."""
    (tmp_path / "cfg.json").write_text(json.dumps(tiny_cfg(12).to_dict()))
    with pytest.raises(Crash):
        train(tiny_cfg(12), seed=5, out_dir=tmp_path / "r", progress=False, checkpoint_every=4,
              on_episode=crash_at(10))
    return tmp_path / "r"


@pytest.mark.parametrize("flags, field", [
    (["--seed", "7"], "seed (run: 5, now: 7)"),
    (["--episodes", "20"], "qlearning.episodes (run: 12, now: 20)"),
    (["--checkpoint-every", "3"], "checkpoint_every (run: 4, now: 3)"),
    (["--ablation", "C"], "ablation (run: \"A\", now: \"C\")"),
])
def test_resume_refuses_a_changed_setting_naming_it(killed_run, capsys, flags, field):
    config = (killed_run / "config.json").read_bytes()
    rc = main(["train", "--out", str(killed_run), "--resume", str(killed_run), "--quiet", *flags])
    err = capsys.readouterr().err
    assert rc == 2 and field in err and "--force" in err and err.count("\n") == 1
    assert (killed_run / "config.json").read_bytes() == config
    assert RunState.load(killed_run, 12)[0].episodes_done == 8


def test_resume_refuses_another_config_file(killed_run, tmp_path, capsys):
    other = tiny_cfg(12)
    other = other.replace(qlearning=other.qlearning.replace(gamma=0.9))
    (tmp_path / "other.json").write_text(json.dumps(other.to_dict()))
    rc = main(["train", "--out", str(killed_run), "--resume", str(killed_run), "--config", str(tmp_path / "other.json")])
    assert rc == 2 and "qlearning.gamma (run: 0.99, now: 0.9)" in capsys.readouterr().err


def test_resume_without_flags_continues_with_the_runs_own_budget_and_seed(killed_run, tmp_path, capsys):
    config = (killed_run / "config.json").read_bytes()
    assert main(["train", "--out", str(killed_run), "--resume", str(killed_run), "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 12
    assert json.loads((killed_run / "train_summary.json").read_text())["episodes"] == 12
    assert (killed_run / "config.json").read_bytes() == config  # never rewritten on a plain resume
    _, meta = load_checkpoint(killed_run / "checkpoint_last.npz")
    assert meta["seed"] == 5 and meta["checkpoint_every"] == 4


def test_a_forced_change_is_recorded_from_the_episode_it_applies(killed_run, capsys):
    assert main(["train", "--out", str(killed_run), "--resume", str(killed_run), "--episodes", "16", "--force",
                 "--quiet"]) == 0
    doc = json.loads((killed_run / "config.json").read_text())
    assert doc["agent"]["qlearning"]["episodes"] == 16
    assert doc["changes"] == [{"episode": 8, "field": "qlearning.episodes", "run": 12, "now": 16}]


def test_a_run_killed_while_writing_its_end_files_is_completed_by_resume(tmp_path):
    cfg = tiny_cfg(8)
    full = train(cfg, seed=0, out_dir=tmp_path / "r", progress=False)
    for name in ("train_summary.json", "learning_curve.csv", "learning_curve.png", "checkpoint.npz"):
        (tmp_path / "r" / name).unlink()
    res = train(cfg, seed=0, out_dir=tmp_path / "r", progress=False, resume=tmp_path / "r")
    assert np.array_equal(res.q, full.q) and res.curve == full.curve
    assert json.loads((tmp_path / "r" / "train_summary.json").read_text())["episodes"] == 8
    assert np.array_equal(load_checkpoint(tmp_path / "r" / "checkpoint.npz")[0], full.q)
    with pytest.raises(RunError, match="is finished"):  # now it is
        train(cfg, seed=0, out_dir=tmp_path / "r", progress=False, resume=tmp_path / "r")


def test_config_changes_names_nested_fields():
    assert config_changes({"a": {"b": 1, "c": [1]}, "d": 2}, {"a": {"b": 2, "c": [1]}, "d": 2}) == [("a.b", 1, 2)]
    assert config_changes({"a": 1}, {"a": 1, "e": 3}) == [("e", None, 3)]
