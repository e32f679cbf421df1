"""Training runs of the ASEQ agent (Algorithm 1) and loading them back.

:func:`train` runs the agent's Q-learning (:class:`agents.aseq_agent.Learner`)
over a scenario suite (by default a seeded randomized suite of malicious and
lawful targets, so the policy generalizes beyond cases A–D), selects the best
table on a validation suite, writes a checkpoint, the resolved config and a
learning curve, and can resume from a checkpoint. :func:`load_policy` turns a
run back into the greedy :class:`agents.aseq_agent.ASEQPolicy`.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from agents.aseq_agent import AgentConfig, ASEQPolicy, Learner, check_compatible, checkpoint_meta, policy_from_checkpoint
from agents.curves import plateau_index
from aseq_marl.model.config import ConfigError
from envs.intersection import IntersectionEnv


def tom_model_for(cfg: AgentConfig):
    """The fitted ToM network an agent of ``cfg`` needs (None without ToM): the default one
    of :func:`aseq_marl.tom_fit.default_model` for ``cfg.tom``."""
    if cfg.tom_order < 1:
        return None
    if cfg.tom.model_file is not None:
        from aseq_marl.method.tom import ToMModel
        model = ToMModel.load(cfg.tom.model_file)
        if model.config.model_fields() != cfg.tom.model_fields():
            raise ValueError(f"ToM model {cfg.tom.model_file!r} was fitted with other bins or structure than "
                             "this config's 'tom' section; fit one for it or use its settings")
        return model.with_config(cfg.tom)
    from aseq_marl.tom_fit import default_model
    return default_model(cfg=cfg.tom)


def make_learner(cfg: AgentConfig, env, seed: int, q: np.ndarray | None = None) -> Learner:
    """A :class:`agents.aseq_agent.Learner` with the ToM model its config needs."""
    return Learner(cfg, env, seed, q, tom_model=tom_model_for(cfg))


@dataclass
class TrainResult:
    q: np.ndarray
    """the selected table: the best on the validation suite (or the last without validation)"""
    curve: list[dict]
    seconds: float
    plateau_episode: int | None
    out_dir: Path | None
    last_q: np.ndarray | None = None
    """the table after the last episode (what ``resume`` continues from)"""
    selected_episode: int | None = None
    selected_score: tuple | None = None
    validations: list | None = None


def plateau_episode(returns: list[float], window: int = 500, fraction: float = 0.95) -> int | None:
    """Episode at which the learning curve has plateaued: the first episode where the
    moving average (``window`` episodes) has made ``fraction`` of its total change
    from its first to its last value. None if the curve is too short or flat."""
    i = plateau_index(returns, window, fraction)
    return None if i is None else i + 1


def train(cfg: AgentConfig, seed: int = 0, out_dir: str | Path | None = None, *, progress: bool = True,
          resume: str | Path | None = None, scenarios=None,
          on_episode: Callable[[int, "Learner"], None] | None = None, checkpoint_every: int | None = None,
          force: bool = False, stop_on_signal: bool = False) -> TrainResult:
    """Train an ASEQ ego (Algorithm 1).

    Parameters
    ----------
    cfg : the agent and run config (budget in ``cfg.qlearning.episodes``)
    seed : seeds the env's scenario draws and the exploration generator
    out_dir : if given, checked (and created) before any work, see
        :func:`aseq_marl.runs.prepare_out_dir`, and locked while the run writes it
        (:class:`aseq_marl.runs.RunLock`); ``config.json`` is written at the start,
        ``checkpoint.npz``, ``checkpoint_last.npz``, ``learning_curve.csv``/``.png`` and
        ``train_summary.json`` at the end
    resume : a checkpoint (or run folder) to continue from. A ``checkpoint_last.npz``
        holds the full :class:`aseq_marl.runs.RunState`, so the continuation equals
        an uninterrupted run (same ε schedule, generator states, curve, selection).
        ``cfg``, ``seed`` and ``checkpoint_every`` must be the run's own
        (:func:`aseq_marl.runs.resume_changes`) unless ``force``
    scenarios : override the training suite
    on_episode : called after each episode (e.g. to record a replay)
    checkpoint_every : with ``out_dir``, write ``checkpoint_last.npz`` and
        ``checkpoint.npz`` atomically every this many episodes (0: only at the end;
        None: 0, or with ``resume`` the run's own interval)
    force : replace the run files of an existing ``out_dir``; with ``resume``,
        continue under changed settings (recorded in ``config.json``'s ``changes``)
    stop_on_signal : with ``out_dir`` (and in the main thread), SIGINT and SIGTERM stop
        the run at its next checkpoint, which is written, and raise
        :class:`aseq_marl.runs.TrainingInterrupted` (``aseq train`` sets it)

    With ``qlearning.training_batch_size`` B > 1 the episodes run in lockstep
    batches (:mod:`agents.batched`), and every ``checkpoint_every`` episodes is a
    barrier: the episodes before it all end before any after it starts. A
    checkpoint therefore never has an episode in flight, and a resumed run equals
    the uninterrupted one at every batch size. The barriers are part of the
    schedule, so a batched run's table depends on ``checkpoint_every`` (0: no
    barrier), and a resumed run keeps its interval.
    """
    from aseq_marl import runs
    if checkpoint_every is not None and (isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int)
                                         or checkpoint_every < 0):
        raise ConfigError(f"checkpoint_every must be a non-negative integer, got {checkpoint_every!r}")
    n = cfg.qlearning.episodes
    if out_dir is not None:
        runs.check_run_folder(out_dir, resume=resume is not None, force=force)
        if Path(out_dir).is_dir():
            runs.RunLock.check(out_dir)  # a live writer: refused before any work
    state, changes = runs.RunState(), []
    if resume is None:
        checkpoint_every = 0 if checkpoint_every is None else checkpoint_every
    else:
        state, changes, checkpoint_every = _resumed(resume, cfg, seed, checkpoint_every, force)
        if state.episodes_done == n:  # killed while writing its end files: write them from the state
            if out_dir is None or not state.exact:
                raise runs.finished_error(resume, n, n, force)
            lock = _lock(out_dir)
            try:
                return _complete(cfg, seed, state, runs.prepare_out_dir(out_dir, resume=True), checkpoint_every)
            finally:
                lock.release()
    env = IntersectionEnv(scenarios=scenarios or cfg.suite.scenarios(), config=cfg.env)
    start = state.episodes_done
    learner = make_learner(cfg, env, seed, state.q)
    lock = _lock(out_dir) if out_dir is not None else None
    stop = runs.StopRequest("aseq train: {signal} received: stopping at the next checkpoint "
                            "(send it again to stop at once)") if out_dir is not None and stop_on_signal else None
    try:
        with stop if stop is not None else contextlib.nullcontext():
            # created after the suite and the ToM model load: a bad one leaves nothing behind
            out = runs.prepare_out_dir(out_dir, resume=resume is not None, force=force) if out_dir is not None else None
            if out is not None:
                _write_config(out, cfg, seed, checkpoint_every, resumed=resume is not None, at=start, changes=changes)
            env.reset(seed=seed + start)
            state.restore(learner, env)
            return _loop(cfg, seed, learner, env, state, out, progress=progress, on_episode=on_episode,
                         checkpoint_every=checkpoint_every, stop=stop, training=None if scenarios else env.scenarios)
    finally:
        if lock is not None:
            lock.release()


def _resumed(resume, cfg: AgentConfig, seed: int, checkpoint_every: int | None, force: bool):
    """The run state to continue from, the settings that differ from the run's own (refused
    with :class:`aseq_marl.runs.RunError` naming them unless ``force``), and the checkpoint
    interval (None: the run's own)."""
    from aseq_marl import runs
    state, meta = runs.RunState.load(resume, cfg.qlearning.episodes, force=force,
                                     finished_ok=_unfinished(resume))
    if checkpoint_every is None:
        checkpoint_every = runs.recorded_interval(meta)
    changes = runs.resume_changes(meta, cfg.to_dict(), seed, checkpoint_every)
    if changes and not force:
        raise runs.RunError(f"--resume {str(resume)!r}: the run was started with other settings: "
                            f"{runs.describe_changes(changes)}; resume without them to continue the run as it "
                            f"was started, or pass --force to continue under the new ones")
    check_compatible(meta, cfg)  # a forced change must still fit the table
    return state, changes, checkpoint_every


def _unfinished(resume) -> bool:
    """Does the run folder of a ``--resume`` checkpoint lack ``train_summary.json`` (the last
    file a finished run writes)?"""
    p = Path(resume)
    return not ((p if p.is_dir() else p.parent) / "train_summary.json").exists()


def _complete(cfg: AgentConfig, seed: int, state, out: Path, checkpoint_every: int) -> TrainResult:
    """The end files of a run whose last checkpoint holds every episode (a kill during its
    end writes), from that checkpoint's state."""
    n = cfg.qlearning.episodes
    curve = sorted(state.curve, key=lambda c: c["episode"])
    result = TrainResult(state.q if state.best_q is None else state.best_q, curve, state.seconds,
                         plateau_episode([c["return"] for c in curve]), out, state.q, state.best_episode,
                         state.best_score, state.validations)
    state.save_selected(out, dict(checkpoint_meta(cfg, seed, n), checkpoint_every=checkpoint_every))
    write_run(result, cfg, seed, n)
    return result


def _lock(out_dir) -> "object":
    """Create the run folder and lock it (:class:`aseq_marl.runs.RunLock`)."""
    from aseq_marl import runs
    try:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise runs.RunError(f"--out {str(out_dir)!r}: {exc.strerror or exc}") from None
    return runs.RunLock(out_dir).acquire()


def _write_config(out: Path, cfg: AgentConfig, seed: int, checkpoint_every: int, *, resumed: bool, at: int,
                  changes: list) -> None:
    """``config.json``: written when a run starts; on resume kept as it is, except that settings
    forced to change are recorded with the episode they apply from (``changes``) and become
    the run's settings."""
    from aseq_marl import runs
    path = out / "config.json"
    doc = runs.read_json(path) if resumed else None
    if resumed and isinstance(doc, dict) and not changes:
        return
    record = {"agent": cfg.to_dict(), "seed": seed, "checkpoint_every": checkpoint_every,
              "environment": runs.environment_info()}
    if isinstance(doc, dict):
        record["changes"] = list(doc.get("changes") or [])
    if changes:
        record.setdefault("changes", []).extend(
            {"episode": at, "field": name, "run": old, "now": new} for name, old, new in changes)
    runs.atomic_write_text(path, json.dumps(record, indent=2))


def _episodes(learner: Learner, batch: int, start: int, n: int, every: int, stop):
    """``(episode, outcome)`` of episodes ``start .. n-1`` as they end. B = 1: one at a
    time; B > 1: lockstep segments that end at every multiple of ``every`` (barriers).
    Once ``stop`` is true no further episode starts after the next barrier (B = 1: the
    next episode; B > 1 without barriers: the running episodes end, a drain)."""
    if batch == 1:
        for ep in range(start, n):
            if stop:
                return
            yield ep, learner.episode(learner.table.epsilon(ep))
        return
    from agents.batched import BatchedLearner
    bl = BatchedLearner(learner, batch)
    if not every:
        yield from bl.train(start, n, halt=lambda: bool(stop))
        return
    a = start
    while a < n and not stop:
        b = min(n, (a // every + 1) * every)
        yield from bl.train(a, b)
        a = b


def _loop(cfg: AgentConfig, seed: int, learner: Learner, env, state, out: Path | None, *, progress: bool,
          on_episode, checkpoint_every: int, stop, training=None) -> TrainResult:
    """The training loop of :func:`train` from ``state`` on: validation and model selection
    (``training``: the training suite's scenarios, which a file's validation samples from),
    checkpoints, the progress bar, and the stop at a checkpoint once ``stop`` (a
    :class:`aseq_marl.runs.StopRequest`) is set."""
    from aseq_marl import runs
    n, start = cfg.qlearning.episodes, state.episodes_done
    validator = Validator(cfg, learner, training) if cfg.qlearning.validate_every else None
    curve = state.curve
    n_before = len(curve)
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n - start, desc=f"train {cfg.ablation}", unit="ep", mininterval=0.5)
    seconds0, done = state.seconds, start
    meta = lambda k: dict(checkpoint_meta(cfg, seed, k), checkpoint_every=checkpoint_every)  # noqa: E731
    for ep, out_ep in _episodes(learner, cfg.qlearning.training_batch_size, start, n, checkpoint_every, stop):
        out_ep["episode"] = ep
        curve.append(out_ep)
        done = start + len(curve) - n_before  # episodes ended (== ep + 1 one at a time; B > 1 ends them out of order)
        if bar is not None:
            bar.update(1)
        if on_episode is not None:
            on_episode(ep, learner)
        if validator is not None and (done % cfg.qlearning.validate_every == 0 or done == n):
            ev = validator.evaluate()
            score = validator.score(ev)
            state.validations.append(dict(ev, episode=done))
            if state.best_score is None or score < state.best_score:
                state.best_q, state.best_score, state.best_episode = learner.table.q.copy(), score, done
        if out is not None and checkpoint_every and done % checkpoint_every == 0 and done < n:
            state.episodes_done, state.seconds = done, seconds0 + time.perf_counter() - t0
            state.write(out, learner, env, meta(done))
        if bar is not None and done % 200 == 1:
            recent = curve[-200:]
            bar.set_postfix(ret=f"{np.mean([c['return'] for c in recent]):.2f}",
                            coll=f"{np.mean([c['collided'] for c in recent]):.3f}")
    seconds = seconds0 + time.perf_counter() - t0
    if bar is not None:
        bar.close()
    curve.sort(key=lambda c: c["episode"])
    if stop and done < n:
        state.episodes_done, state.seconds = done, seconds
        state.write(out, learner, env, meta(done))
        import signal as _signal
        raise runs.TrainingInterrupted(
            f"stopped by {_signal.Signals(stop.signum).name} after {done} of {n} episodes; checkpoint written to "
            f"{str(out / 'checkpoint_last.npz')!r}; continue with: aseq train --out {out} --resume {out}", stop.signum)
    plateau = plateau_episode([c["return"] for c in curve])
    result = TrainResult(learner.table.q if state.best_q is None else state.best_q, curve, seconds, plateau,
                         out, learner.table.q, state.best_episode, state.best_score, state.validations)
    if out is not None:
        state.episodes_done, state.seconds = n, seconds
        state.write(out, learner, env, meta(n))
        write_run(result, cfg, seed, n)
    return result


VALIDATION_SEED_OFFSET = 7919
"""The validation suite is drawn with ``suite.seed + VALIDATION_SEED_OFFSET`` (a prime far from
the small seeds of training and evaluation suites)."""


def validation_suite(cfg: AgentConfig, training: list | None = None) -> list:
    """The validation suite of ``cfg``: ``qlearning.validation_scenarios`` scenarios.

    Without ``suite.file``: a random suite of that size drawn like the training suite with
    seed ``suite.seed + VALIDATION_SEED_OFFSET``. With ``suite.file`` (``training``: its
    scenarios, when already loaded): a sample of that many of the file's scenarios, without
    replacement and in file order (all of them when it holds fewer), drawn by a generator of
    the same seed — fixed by the config, the same for every training seed, and apart from the
    env's generator that draws the training episodes, so validation costs at most
    ``validation_scenarios`` episodes however large the file."""
    n, seed = cfg.qlearning.validation_scenarios, cfg.suite.seed + VALIDATION_SEED_OFFSET
    if cfg.suite.file is None:
        return replace(cfg.suite, n=n, seed=seed).scenarios()
    suite = list(training) if training is not None else cfg.suite.scenarios()
    if len(suite) <= n:
        return suite
    picked = np.sort(np.random.default_rng(seed).choice(len(suite), size=n, replace=False))
    return [suite[i] for i in picked]


class Validator:
    """Greedy evaluation of the current table on a fixed validation suite
    (:func:`validation_suite`: seeded apart from the training draws and from any evaluation
    suite; a bounded sample of a training file), for model selection.

    Score (lower is better): ``(w * collisions + time-outs, mean crossing steps)``
    with ``w = qlearning.validation_collision_weight`` — collisions first alone would
    select the early, over-cautious tables that hardly cross.
    """

    def __init__(self, cfg: AgentConfig, learner: Learner, training: list | None = None):
        suite = validation_suite(cfg, training)
        self.names = [sc.name for sc in suite]
        self.learner = Learner(cfg, IntersectionEnv(scenarios=suite, config=cfg.env), seed=0, tom_model=learner.tom_model)
        # shared: evaluates the live table (its player too, which holds the table it was built with;
        # before, the one-at-a-time path played that fresh table and every validation read the same)
        self.learner.table = self.learner.player.table = learner.table
        self._batched = None
        if cfg.qlearning.batch_size > 1:  # greedy episodes depend only on the table: same outcomes in a batch
            from agents.batched import BatchedLearner
            self._batched = BatchedLearner(self.learner, min(cfg.qlearning.batch_size, len(self.names)))

    def evaluate(self) -> dict:
        if self._batched is not None:
            outs = self._batched.play(self.names)
        else:
            outs = [self.learner.episode(0.0, learn=False, scenario=name, rewards=False) for name in self.names]
        crossed = [o["steps"] for o in outs if o["cleared"]]
        return {"collisions": sum(o["collided"] for o in outs),
                "timeouts": sum(not o["cleared"] and not o["collided"] for o in outs),
                "mean_steps_to_cross": float(np.mean(crossed)) if crossed else math.inf}

    def score(self, ev: dict) -> tuple[float, float]:
        w = self.learner.cfg.qlearning.validation_collision_weight
        return (w * ev["collisions"] + ev["timeouts"], ev["mean_steps_to_cross"])


def write_run(result: TrainResult, cfg: AgentConfig, seed: int, episodes_done: int) -> None:
    """The end-of-run files; each written atomically, ``train_summary.json`` last (its
    presence marks a finished run). The checkpoints are written by :func:`train`."""
    from aseq_marl.model.files import atomic_write_via
    from aseq_marl.runs import atomic_write_text
    out = result.out_dir
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO(newline="")
    wr = csv.DictWriter(buf, fieldnames=["episode", "return", "return_raw", "steps", "collided", "cleared", "scenario"])
    wr.writeheader()
    for row in result.curve:
        wr.writerow(row)
    atomic_write_text(out / "learning_curve.csv", buf.getvalue())
    atomic_write_via(out / "learning_curve.png", lambda tmp: plot_learning_curve(result.curve, tmp, result.plateau_episode))
    atomic_write_text(out / "train_summary.json", json.dumps({
        "episodes": episodes_done, "seconds": result.seconds, "plateau_episode": result.plateau_episode,
        "selected_episode": result.selected_episode, "validation_score": result.selected_score,
        "validations": result.validations,
        "final_collision_rate_last_1000": float(np.mean([c["collided"] for c in result.curve[-1000:]])) if result.curve else None,
    }, indent=2))


def plot_learning_curve(curve: list[dict], path: Path, plateau: int | None = None, window: int = 200) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    eps = np.array([c["episode"] for c in curve])
    ret = np.array([c["return"] for c in curve])
    col = np.array([c["collided"] for c in curve], dtype=float)
    w = max(1, min(window, len(ret) // 5 or 1))
    ma = np.convolve(ret, np.ones(w) / w, mode="valid")
    cma = np.convolve(col, np.ones(w) / w, mode="valid")
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(eps, ret, color="0.8", lw=0.5, label="episode return")
    ax.plot(eps[w - 1:], ma, color="C0", lw=1.5, label=f"moving average ({w})")
    if plateau is not None:
        ax.axvline(plateau, color="C2", ls="--", label=f"plateau ≈ episode {plateau}")
    ax.set_xlabel("episode")
    ax.set_ylabel("shaped return")
    ax2 = ax.twinx()
    ax2.plot(eps[w - 1:], cma, color="C3", lw=1, label="collision rate")
    ax2.set_ylabel("collision rate", color="C3")
    ax2.set_ylim(0, 1)
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="upper left", fontsize=7, ncol=2, framealpha=0.9)
    ax.set_title("ASEQ learning curve")
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def load_policy(path: str | Path, env: IntersectionEnv) -> ASEQPolicy:
    """A run directory written by :func:`train` or a checkpoint file -> greedy policy on ``env``."""
    from agents.aseq_agent import load_table
    _, cfg, _ = load_table(path)
    return policy_from_checkpoint(path, env, tom_model=tom_model_for(cfg))
