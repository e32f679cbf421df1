"""The random-kills trial: a training run killed again and again ends with the uninterrupted table.

One ``aseq train`` runs uninterrupted; a second, with the same settings, is stopped
``--kills`` times at random moments (kill -9, SIGINT and SIGTERM in turn) and
resumed with ``--resume`` after each stop (started afresh with ``--force`` when no
checkpoint exists yet). The trial then compares the two folders' final and
selected tables and learning curves. The kill moments come from a generator seeded
with ``--seed``::

    python -m aseq_marl.kill_trial --out logs/kills --kills 6 --seed 11 [--config CFG.json] [--report docs/reports/resume_kills.md]

Each stop waits until its process has written a checkpoint beyond the one it resumed
from (so every stop finds the run in progress), then lands ``u x S`` later, with ``S``
the uninterrupted run's time per checkpoint interval and ``u`` uniform in [0, 1]: at a
random moment between two checkpoints, with episodes in flight. The last process runs
the run to its end.
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SIGNALS = (signal.SIGKILL, signal.SIGINT, signal.SIGTERM)


def _default_sigint() -> None:
    """In the child: SIGINT at its default, so that the trial's SIGINT reaches ``aseq train``
    even when the trial itself runs with SIGINT ignored (``nohup``, a background job)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _done(run: Path) -> int | None:
    from agents.aseq import CheckpointError, load_checkpoint
    try:
        return int(load_checkpoint(run / "checkpoint_last.npz")[1]["episodes_done"])
    except CheckpointError:
        return None


def trial(out: Path, kills: int, seed: int, config: str | None = None, checkpoint_every: int | None = None) -> dict:
    """Run the trial into ``out`` (``out/full``, ``out/cut``); returns its record."""
    from agents.aseq import load_checkpoint
    from agents.aseq_agent import AgentConfig
    cmd = [sys.executable, "-m", "aseq_marl.cli", "train", "--quiet"]
    settings = (["--config", config] if config else []) + (
        ["--checkpoint-every", str(checkpoint_every)] if checkpoint_every is not None else [])
    run_cfg = AgentConfig.from_file_dict(json.loads(Path(config).read_text())) if config else AgentConfig()
    episodes = run_cfg.qlearning.episodes
    t0 = time.monotonic()
    subprocess.run(cmd + settings + ["--out", str(out / "full")], check=True, capture_output=True)
    full_s = time.monotonic() - t0
    every = json.loads((out / "full" / "config.json").read_text())["checkpoint_every"]
    segment_s = full_s * every / episodes if every else full_s / (kills + 1)
    rng, cut, stops = random.Random(seed), out / "cut", []
    for k in range(kills + 1):
        before = _done(cut)
        args = ["--out", str(cut), "--resume", str(cut)] if before is not None else settings + ["--out", str(cut), "--force"]
        p = subprocess.Popen(cmd + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=_default_sigint)
        sig = SIGNALS[k % len(SIGNALS)] if k < kills else None
        if sig is not None:
            while p.poll() is None and (_done(cut) or 0) <= (before or 0):
                time.sleep(0.05)
            time.sleep(rng.uniform(0.0, 1.0) * segment_s)
            p.send_signal(sig)
        _, err = p.communicate()
        lines = err.strip().splitlines()
        stops.append({"stop": k + 1, "signal": sig.name if sig is not None else None, "resumed_from": before,
                      "exit_code": p.returncode, "checkpoint_after": _done(cut), "last_line": lines[-1] if lines else ""})
    same = {}
    for name in ("checkpoint.npz", "checkpoint_last.npz"):
        same[name] = bool(np.array_equal(load_checkpoint(out / "full" / name)[0], load_checkpoint(cut / name)[0]))
    same["learning_curve.csv"] = (out / "full" / "learning_curve.csv").read_text() == (cut / "learning_curve.csv").read_text()
    summary = [json.loads((d / "train_summary.json").read_text()) for d in (out / "full", cut)]
    same["selected_episode"] = summary[0]["selected_episode"] == summary[1]["selected_episode"]
    return {"episodes": episodes, "batch_size": run_cfg.qlearning.training_batch_size,
            "checkpoint_every": every,
            "kills": kills, "seed": seed, "uninterrupted_s": round(full_s, 1), "stops": stops, "identical": same}


def report(record: dict, command: str) -> str:
    """The trial as markdown."""
    lines = ["# Random-kills trial", "", f"`{command}`", "",
             f"{record['episodes']} episodes, lockstep batch {record['batch_size']}, a checkpoint (barrier) every "
             f"{record['checkpoint_every']} episodes; the uninterrupted run took {record['uninterrupted_s']} s.", "",
             "| stop | signal | resumed from episode | exit code | checkpoint after | last line |", "|---|---|---|---|---|---|"]
    for s in record["stops"]:
        lines.append(f"| {s['stop']} | {s['signal'] or '(runs to the end)'} | {s['resumed_from'] if s['resumed_from'] is not None else '(fresh)'} "
                     f"| {s['exit_code']} | {s['checkpoint_after']} | {s['last_line'].replace('|', '/')} |")
    lines += ["", "| compared with the uninterrupted run | identical |", "|---|---|"]
    lines += [f"| {k} | {'yes' if v else '**no**'} |" for k, v in record["identical"].items()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aseq_marl.kill_trial", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="folder for the two runs (must not exist)")
    ap.add_argument("--kills", type=int, default=6, help="stops before the run may end (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=11, help="seeds the kill moments (default: %(default)s)")
    ap.add_argument("--config", help="an AgentConfig JSON file (default: the defaults)")
    ap.add_argument("--checkpoint-every", type=int, help="aseq train's --checkpoint-every (default: its default)")
    ap.add_argument("--report", help="write the markdown report here")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if out.exists():
        ap.error(f"--out {str(out)!r} exists")
    out.mkdir(parents=True)
    record = trial(out, args.kills, args.seed, args.config, args.checkpoint_every)
    from aseq_marl.model.files import atomic_write_text
    atomic_write_text(out / "trial.json", json.dumps(record, indent=2))
    command = "python -m aseq_marl.kill_trial " + " ".join(a for a in (argv if argv is not None else sys.argv[1:]))
    if args.report:
        atomic_write_text(args.report, report(record, command))
    print(report(record, command))
    return 0 if all(record["identical"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
