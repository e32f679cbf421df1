"""Run folders: checked before work starts, written atomically, resumable after a crash.

A training run (``aseq train --out DIR``) keeps in ``DIR``:

* ``config.json`` — the resolved config, the seed, and the library versions and
  platform (:func:`environment_info`), written when the run starts;
* ``checkpoint_last.npz`` — every ``--checkpoint-every N`` episodes and at the
  end: everything needed to continue *exactly* (:class:`RunState`): the table
  after the last episode and its visit counts, the state of the exploration
  generator and of the env's scenario generator, the learning curve so far and
  the model-selection state (best table, its score and episode, the
  validations). The ε schedule follows from ``episodes_done`` and the config;
* ``checkpoint.npz`` — the table model selection picked so far (what
  ``aseq eval --policy DIR`` plays, so a killed run's folder is usable);
* at the end: ``learning_curve.csv``/``.png`` and ``train_summary.json``;
* ``.aseq.lock`` while a process writes the run (:class:`RunLock`).

A run resumes from its own state: ``--resume`` continues with the config, seed,
budget and checkpoint interval the checkpoint records, and a different one is
refused unless forced (:func:`resume_changes`). With lockstep batches
(``qlearning.training_batch_size`` B > 1) every checkpoint is a barrier: the
slots finish their episodes before it is written and new ones start after it,
so a checkpoint holds no episode in flight and a killed run continues from it
exactly as the uninterrupted run went on. SIGINT and SIGTERM stop a run at its
next barrier with a checkpoint (:class:`StopRequest`).

Every file is written under a temporary name in the same folder and moved into
place with ``os.replace``; temporaries left by a killed process are removed
when the next run on the folder starts (:func:`prepare_out_dir`).
"""

from __future__ import annotations

import errno
import json
import os
import platform
import signal
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.aseq import CheckpointError, load_checkpoint, save_checkpoint
from aseq_marl.model.files import atomic_write_text, default_file_mode  # noqa: F401 (part of this module's API)

RUN_FILES = ("checkpoint.npz", "checkpoint_last.npz", "config.json", "learning_curve.csv", "learning_curve.png",
             "train_summary.json")
"""The files a training run writes (``--force`` removes these and ``recordings/`` only)."""

STATE_KIND = "run-state"
"""``meta["kind"]`` of a checkpoint that holds a :class:`RunState`."""

_CURVE = (("episode", np.int64), ("return", np.float64), ("return_raw", np.float64), ("steps", np.int64),
          ("collided", np.bool_), ("cleared", np.bool_), ("scenario", str))

_LIBRARIES = ("numpy", "gymnasium", "pettingzoo", "torch", "torchrl", "tensordict", "pgmpy", "rerun-sdk",
              "matplotlib", "scipy", "pandas", "networkx", "tqdm")


LOCK_NAME = ".aseq.lock"
"""The lock file of a folder a process writes (:class:`RunLock`)."""


class RunError(ValueError):
    """A run folder cannot be used: it exists with files, is not writable, is in use, or the run is finished."""


class TrainingInterrupted(RunError):
    """A run stopped on SIGINT or SIGTERM after writing a checkpoint (the CLI exits with 128 + signal)."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


# ----------------------------------------------------------------------------
# output folders
# ----------------------------------------------------------------------------

def check_out_path(out: str | os.PathLike, *, what: str = "--out", directory: bool = True) -> Path:
    """Raise :class:`RunError` unless ``out`` can be created or written: not empty, not
    (for a folder) an existing file, no file among its parents, and the nearest existing
    ancestor writable (tested by creating a file there, which also catches read-only
    file systems). Nothing is created."""
    if out is None or str(out).strip() == "":
        raise RunError(f"{what} must not be empty")
    p = Path(out)
    if "\x00" in str(out):
        raise RunError(f"{what} must not contain a NUL character")
    if p.exists():
        if directory and not p.is_dir():
            raise RunError(f"{what} {str(p)!r} exists and is not a folder")
        if not directory and p.is_dir():
            raise RunError(f"{what} {str(p)!r} is a folder, expected a file name")
    anc = p if (directory and p.is_dir()) else p.parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise RunError(f"{what} {str(p)!r}: its parent {str(anc)!r} is a file")
    try:
        fd, probe = tempfile.mkstemp(dir=anc, prefix=".aseq-write-test", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise RunError(f"{what} {str(p)!r}: cannot write in {str(anc)!r} ({exc.strerror or exc})") from None
    return p


def check_run_folder(out: str | os.PathLike, *, resume: bool = False, force: bool = False) -> Path:
    """The checks of :func:`prepare_out_dir` without creating anything: :func:`check_out_path`,
    and an existing folder with files is an error unless ``resume`` or ``force``."""
    p = check_out_path(out)
    if p.is_dir() and any(f.name != LOCK_NAME for f in p.iterdir()) and not (resume or force):
        raise RunError(f"--out {str(p)!r} already holds files; pass --resume DIR/checkpoint_last.npz to continue "
                       f"that run, --force to replace it, or choose a new folder")
    return p


def prepare_out_dir(out: str | os.PathLike, *, resume: bool = False, force: bool = False) -> Path:
    """Check and create a run folder before any work starts.

    An existing folder with files is an error unless ``resume`` (continue in it) or
    ``force`` (its previous run files, :data:`RUN_FILES` and ``recordings/``, and a baseline
    run's files, are removed, so old and new files never mix and ``aseq eval --policy DIR``
    plays the new run). Temporaries a killed run left are removed.
    """
    p = check_run_folder(out, resume=resume, force=force)
    try:
        p.mkdir(parents=True, exist_ok=True)
        if force and not resume:
            for name in RUN_FILES:
                (p / name).unlink(missing_ok=True)
            rec = p / "recordings"
            if rec.is_dir():
                for f in rec.glob("*.rrd"):
                    f.unlink()
            from aseq_marl.outputs import remove_other_runs
            remove_other_runs(p, keep="aseq")  # a baseline run's files too: a folder never holds two runs
        clean_stale_temps(p)
    except OSError as exc:
        raise RunError(f"--out {str(p)!r}: {exc.strerror or exc}") from None
    return p


def clean_stale_temps(directory: Path) -> list[Path]:
    """Remove the temporaries an interrupted atomic write left (``<run file>*.tmp``)."""
    removed = []
    for f in directory.glob("*.tmp"):
        if f.is_file() and any(f.name.startswith(n) or f.name.startswith("." + n) for n in RUN_FILES):
            f.unlink(missing_ok=True)
            removed.append(f)
    return removed


def environment_info() -> dict[str, Any]:
    """Library versions and the platform, for every run's ``config.json`` (results differ
    across library versions and numeric kernels; issue 12)."""
    from importlib import metadata
    libs = {}
    for name in _LIBRARIES:
        try:
            libs[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            libs[name] = None
    return {"python": sys.version.split()[0], "implementation": platform.python_implementation(),
            "platform": platform.platform(), "machine": platform.machine(), "processor": platform.processor(),
            "cpu_count": os.cpu_count(), "libraries": libs}


# ----------------------------------------------------------------------------
# the resumable state
# ----------------------------------------------------------------------------

@dataclass
class RunState:
    """What a run needs to continue exactly where it stopped (see the module docstring)."""

    episodes_done: int = 0
    curve: list[dict] = field(default_factory=list)
    validations: list[dict] = field(default_factory=list)
    best_q: np.ndarray | None = None
    best_score: tuple | None = None
    best_episode: int | None = None
    seconds: float = 0.0
    """training time of the episodes before this process (s)"""
    rng_state: dict | None = None
    """the exploration generator's ``bit_generator.state``"""
    env_rng_state: dict | None = None
    """the env's scenario generator's ``bit_generator.state``"""
    q: np.ndarray | None = None
    visits: np.ndarray | None = None

    @property
    def exact(self) -> bool:
        """Does it carry the generator states (so the continuation equals an uninterrupted run)?"""
        return self.rng_state is not None and self.env_rng_state is not None

    # -- capture / restore ----------------------------------------------------

    def capture(self, learner, env) -> None:
        """Take the table, visit counts and generator states from a live learner and env."""
        self.q = learner.table.q
        self.visits = learner.table.visits
        self.rng_state = learner.rng.bit_generator.state
        self.env_rng_state = env.np_random.bit_generator.state

    def restore(self, learner, env) -> None:
        """Put visit counts and generator states back into a learner built on :attr:`q`."""
        if self.visits is not None:
            if self.visits.shape != learner.table.visits.shape:
                raise CheckpointError(f"checkpoint visit counts have shape {self.visits.shape}, "
                                      f"the table {learner.table.visits.shape}")
            learner.table.visits[:] = self.visits
        try:
            if self.rng_state is not None:
                learner.rng.bit_generator.state = self.rng_state
            if self.env_rng_state is not None:
                env.np_random.bit_generator.state = self.env_rng_state
        except (TypeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"checkpoint generator state is invalid: {exc}") from None

    # -- files ----------------------------------------------------------------

    def write(self, out: Path, learner, env, meta: dict) -> None:
        """Checkpoint a live run into ``out``: ``checkpoint_last.npz`` (this state) and
        ``checkpoint.npz`` (the table selected so far, what ``aseq eval`` plays)."""
        self.capture(learner, env)
        self.save(out / "checkpoint_last.npz", meta)
        self.save_selected(out, meta)

    def save_selected(self, out: Path, meta: dict) -> Path:
        """Write ``checkpoint.npz``: the table model selection picked, or the last one without a selection."""
        selected = self.q if self.best_q is None else self.best_q
        return save_checkpoint(out / "checkpoint.npz", selected, dict(meta, selected_episode=self.best_episode,
                                                                      validation_score=self.best_score))

    def save(self, path: Path, meta: dict) -> Path:
        """Write ``checkpoint_last.npz`` (atomic; checksummed by :func:`save_checkpoint`)."""
        arrays = {"visits": self.visits}
        if self.best_q is not None:
            arrays["best_q"] = self.best_q
        curve = sorted(self.curve, key=lambda c: c["episode"])  # lockstep batches end episodes out of order
        for name, dtype in _CURVE:
            col = [c[name] for c in curve]
            arrays[f"curve_{name}"] = np.array(col, dtype=dtype) if col else np.zeros(0, dtype=dtype if dtype is not str else "<U1")
        state = {"episodes_done": self.episodes_done, "validations": self.validations,
                 "best_score": list(self.best_score) if self.best_score is not None else None,
                 "best_episode": self.best_episode, "seconds": self.seconds,
                 "rng_state": self.rng_state, "env_rng_state": self.env_rng_state}
        return save_checkpoint(path, self.q, dict(meta, kind=STATE_KIND, episodes_done=self.episodes_done,
                                                  run_state=state), arrays=arrays)

    @classmethod
    def load(cls, path: str | os.PathLike, episodes: int, *, force: bool = False,
             finished_ok: bool = False) -> tuple["RunState", dict]:
        """Read a checkpoint to resume from, for a run of ``episodes`` episodes (``force``:
        the budget may differ from the run's own, see :func:`resume_changes`;
        ``finished_ok``: a checkpoint of exactly ``episodes`` episodes is returned, not
        refused as a finished run).

        A :data:`STATE_KIND` checkpoint gives the full state; an older or a plain table
        checkpoint (``checkpoint.npz``) gives the table and ``episodes_done`` only (the
        curve then starts at the resumed episode and the generators are re-seeded)."""
        p = Path(path)
        if p.is_dir():
            p = p / "checkpoint_last.npz"
        q, meta, arrays = load_checkpoint(p, arrays=True)
        done = meta.get("episodes_done", 0)
        if isinstance(done, bool) or not isinstance(done, int) or done < 0:
            raise CheckpointError(f"checkpoint {str(p)!r}: episodes_done must be a non-negative integer, got {done!r}")
        if done > episodes or (done == episodes and not finished_ok):
            raise finished_error(p, done, episodes, force)
        st = cls(episodes_done=done, q=q)
        if meta.get("kind") != STATE_KIND:
            return st, meta
        raw = meta.get("run_state")
        try:
            if not isinstance(raw, dict) or raw.get("episodes_done") != done:
                raise CheckpointError("its run state does not match episodes_done")
            st.visits = arrays["visits"]
            if st.visits.shape != q.shape or st.visits.dtype != np.int64:
                raise CheckpointError("visit counts do not match the table")
            st.best_q = arrays.get("best_q")
            if st.best_q is not None and (st.best_q.shape != q.shape or not np.isfinite(st.best_q).all()):
                raise CheckpointError("the selected table does not match the table or is not finite")
            cols = {name: arrays[f"curve_{name}"] for name, _ in _CURVE}
            if any(c.ndim != 1 or len(c) != done for c in cols.values()):
                raise CheckpointError(f"the learning curve does not hold {done} episodes")
            st.curve = [{"episode": int(e), "return": float(r), "return_raw": float(rr), "steps": int(s),
                         "collided": bool(c), "cleared": bool(cl), "scenario": str(n)}
                        for e, r, rr, s, c, cl, n in zip(*(cols[name] for name, _ in _CURVE))]
            if [c["episode"] for c in st.curve] != list(range(done)):
                raise CheckpointError("the learning curve's episodes are not 0 .. episodes_done - 1")
            st.validations = list(raw.get("validations") or [])
            score = raw.get("best_score")
            st.best_score = tuple(float(x) for x in score) if score is not None else None
            st.best_episode = raw.get("best_episode")
            st.seconds = float(raw.get("seconds", 0.0))
            st.rng_state, st.env_rng_state = raw.get("rng_state"), raw.get("env_rng_state")
            if not (isinstance(st.rng_state, dict) and isinstance(st.env_rng_state, dict)):
                raise CheckpointError("the generator states are missing")
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, CheckpointError):
                raise CheckpointError(f"checkpoint {str(p)!r}: {exc}") from None
            raise CheckpointError(f"checkpoint {str(p)!r}: its run state is invalid ({exc})") from None
        return st, meta


def read_json(path: Path) -> Any:
    """JSON from ``path`` (a run's own file, read as :func:`aseq_marl.model.files.read_json` reads
    any: bounded, no FIFO, no repeated key) or None when it is missing, unreadable or invalid."""
    from aseq_marl.model import files
    try:
        return files.read_json(path, what="run file")
    except (OSError, ValueError, RecursionError):
        return None


# ----------------------------------------------------------------------------
# one writer per folder
# ----------------------------------------------------------------------------

class RunLock:
    """An exclusive lock on a folder while a process writes it.

    The lock is an advisory ``flock`` on :data:`LOCK_NAME` in the folder, which holds
    the writer's PID. The kernel drops the lock when its process dies however it
    dies (kill -9 included), so a lock file left behind by a dead process is stale:
    the next writer takes it over and says so on stderr. A live writer's lock
    refuses a second writer with :class:`RunError` naming its PID.
    """

    def __init__(self, folder: str | os.PathLike):
        self.path = Path(folder) / LOCK_NAME
        self._fd: int | None = None

    @staticmethod
    def _holder(fd: int) -> str:
        try:
            text = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
        except OSError:
            text = ""
        return text.split()[0] if text else "unknown"

    def acquire(self) -> "RunLock":
        """Take the lock or raise :class:`RunError`; the folder must exist."""
        import fcntl
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            raise RunError(f"cannot lock {str(self.path.parent)!r}: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = self._holder(fd)
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise RunError(f"{str(self.path.parent)!r} is in use by another writer (process {holder}); "
                               f"wait for it to end or choose another folder") from None
            raise RunError(f"cannot lock {str(self.path.parent)!r}: {exc.strerror or exc}") from None
        previous = self._holder(fd)
        if previous not in ("unknown", str(os.getpid())):
            print(f"aseq: notice: taking over the lock of {str(self.path.parent)!r} left by process {previous}, "
                  f"which no longer runs", file=sys.stderr)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        """Drop the lock and remove its file (a no-op when not held)."""
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        except OSError:
            pass
        os.close(self._fd)  # closing the descriptor releases the flock
        self._fd = None

    @classmethod
    def check(cls, folder: str | os.PathLike) -> None:
        """Refuse (:class:`RunError`) when a live process holds the folder's lock; takes nothing."""
        if (Path(folder) / LOCK_NAME).exists():
            cls(folder).acquire()._release_quietly()

    def _release_quietly(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


# ----------------------------------------------------------------------------
# resuming a run as it was started
# ----------------------------------------------------------------------------

def config_changes(old: Any, new: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """The fields (dotted names) where two config mappings differ, with both values."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new)):
            name = f"{prefix}.{key}" if prefix else str(key)
            out += config_changes(old.get(key), new.get(key), name)
        return out
    return [] if old == new else [(prefix, old, new)]


def resume_changes(meta: dict, cfg_dict: dict, seed: int, checkpoint_every: int) -> list[tuple[str, Any, Any]]:
    """What a resumed run would change against the checkpoint's run: config fields, the seed
    and the checkpoint interval (which places the barriers of a batched run)."""
    changes = config_changes(meta.get("config", {}), cfg_dict)
    if meta.get("seed") != seed:
        changes.append(("seed", meta.get("seed"), seed))
    if "checkpoint_every" in meta and meta["checkpoint_every"] != checkpoint_every:
        changes.append(("checkpoint_every", meta["checkpoint_every"], checkpoint_every))
    return changes


def recorded_interval(meta: dict, default: int = 0) -> int:
    """The checkpoint interval a checkpoint's metadata records (``default`` when it has none
    or holds no non-negative integer)."""
    every = meta.get("checkpoint_every", default)
    return every if isinstance(every, int) and not isinstance(every, bool) and every >= 0 else default


def finished_error(path, done: int, episodes: int, force: bool) -> RunError:
    """The refusal to resume a run that has done its ``episodes`` (``done`` of them)."""
    how = "pass a larger --episodes" if force else "pass a larger --episodes with --force"
    return RunError(f"the run in {str(path)!r} is finished: {done} of {episodes} episodes done; {how} to continue it")


def describe_changes(changes: list[tuple[str, Any, Any]], limit: int = 4) -> str:
    """``field (run: a, now: b)`` for the first ``limit`` changes."""
    parts = [f"{name} (run: {json.dumps(a)}, now: {json.dumps(b)})" for name, a, b in changes[:limit]]
    more = f" and {len(changes) - limit} more" if len(changes) > limit else ""
    return ", ".join(parts) + more


# ----------------------------------------------------------------------------
# stopping at a checkpoint on SIGINT / SIGTERM
# ----------------------------------------------------------------------------

class StopRequest:
    """SIGINT and SIGTERM handlers for the span of a run (main thread only).

    The first signal sets :attr:`signum`; the run ends at its next barrier after
    writing a checkpoint. A second signal stops at once (``KeyboardInterrupt``); the
    last checkpoint on disk then stands. A signal the process ignores (``SIG_IGN``, as
    ``nohup`` and a shell's background jobs set SIGINT) stays ignored.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, notice: str = ""):
        self.signum: int | None = None
        self.notice = notice
        self._old: dict = {}

    def __bool__(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        if self.notice:
            print(f"\n{self.notice.format(signal=signal.Signals(signum).name)}", file=sys.stderr, flush=True)

    def __enter__(self) -> "StopRequest":
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                if signal.getsignal(s) is not signal.SIG_IGN:
                    self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old = {}
