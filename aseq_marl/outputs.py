"""Output paths: what a command may write, checked before it does any work (docs/files.md).

Every command that writes a file calls these checks first, so a refused command has done
no work and written nothing; each refusal is one line naming the flag, the path and why.

A file output (``--out`` of ``eval``, ``scenarios``, ``tom fit``; the per-episode lines
beside ``eval``'s JSON; the rows beside the fault table) is refused when it is

* **a link or a special file**: a symbolic link, a FIFO, a socket, a character or block
  device (outputs are regular files; a write never goes through a link and never turns
  ``/dev/null`` into a file), or a folder;
* **an input of the command** (the ``--policy`` checkpoint, the ``--scenarios`` file, ...);
* **a run's own file**: in a run folder (one holding a run's marker: ``checkpoint.npz``,
  ``checkpoint_last.npz``, ``baseline.json``, ``adversary_config.json``), every name a run
  writes (:func:`run_file_names`), whether or not it exists yet — ``train_summary.json``
  written into an unfinished run would mark it finished;
* **an existing policy or recording file**: ``.npz`` (checkpoints), ``.pt`` (weights),
  ``.rrd`` (recordings), ``.rbl`` (their blueprints) — no command writes a report there;
* **an existing file**, unless ``--force``. No output is recognised as "a previous output
  of the same command": an existing file is replaced only when asked.

The first four hold with ``--force`` too. Only a path's last component is checked for a
link: an output folder may be a link to a folder (a ``logs/`` on another disk).

Folder outputs: a recordings folder (:func:`check_record_folder`) is new or empty, or
``--force``; a folder whose command writes known names (:func:`check_output_folder`,
``aseq compare``) checks each name as a file output; an experiment's folder
(:func:`check_new_folder`) is new or empty. Run folders follow
:func:`aseq_marl.runs.check_run_folder` (new or empty, ``--force`` to replace), and a folder
never holds two kinds of run (:func:`replace_run`, :func:`remove_other_runs`), so
``aseq eval --policy DIR`` plays the folder's own policy.

The writers (:mod:`aseq_marl.model.files`) refuse on their own to replace anything but a
regular file; these checks add what only a command knows: its flags, inputs and ``--force``.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Iterable, Sequence

from aseq_marl.model.files import OutputPathError, special_kind

DATA_SUFFIXES = {".npz": "a checkpoint", ".pt": "a weights file", ".rrd": "a recording", ".rbl": "a recording's blueprint"}
"""Files of policies and recordings: an existing one is never replaced by a command's report."""

RUN_MARKERS = ("checkpoint.npz", "checkpoint_last.npz", "baseline.json", "adversary_config.json")
"""A folder holding one of these is a run folder (of ``aseq train``, ``aseq baselines train``,
``aseq adversary``, or a learned target's folder)."""

Output = tuple[str, "str | os.PathLike"]
"""``(flag, path)`` of one output or input, the flag naming it in errors."""


def _q(path) -> str:
    return repr(str(path))


# ----------------------------------------------------------------------------
# what a run folder holds
# ----------------------------------------------------------------------------

def run_kinds() -> dict[str, tuple[tuple[str, ...], tuple[str, ...]]]:
    """``{kind: (files, folders)}`` a run of each kind writes at the top of its folder: ``aseq``
    (:data:`aseq_marl.runs.RUN_FILES`, ``recordings/``) and ``baseline``
    (:data:`agents.baselines.common.RUN_FILES`, ``log/``)."""
    from agents.baselines import common
    from aseq_marl.runs import RUN_FILES
    return {"aseq": (RUN_FILES, ("recordings",)), "baseline": (common.RUN_FILES, (common.LOG_DIR,))}


def run_file_names() -> frozenset[str]:
    """Every file name a run writes in its folder: the run files of every kind, the markers,
    and the files of an adversary run and of a learned target's folder."""
    names = {n for files, _ in run_kinds().values() for n in files}
    return frozenset(names | set(RUN_MARKERS) | {"report.json", "report.md", "scenarios.toml", "ego_suite.toml"})


def is_run_folder(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` holds a run's marker (:data:`RUN_MARKERS`)."""
    return any(os.path.lexists(Path(folder) / m) for m in RUN_MARKERS)


def kinds_in(folder: str | os.PathLike) -> list[str]:
    """The kinds of run whose files ``folder`` holds (``aseq``: a checkpoint; ``baseline``:
    ``baseline.json`` or ``policy.pt``)."""
    from agents.baselines import common
    p = Path(folder)
    found = []
    if (p / "checkpoint.npz").exists() or (p / "checkpoint_last.npz").exists():
        found.append("aseq")
    if (p / common.MARKER).exists() or (p / common.WEIGHTS).exists():
        found.append("baseline")
    return found


def remove_run_files(folder: str | os.PathLike, kinds: Iterable[str]) -> list[Path]:
    """Remove the run files and run subfolders (:func:`run_kinds`) of each of ``kinds`` from
    ``folder``; returns what was removed. Links are removed as links (their targets are
    untouched); files that are no run's are left alone."""
    p = Path(folder)
    removed = []
    table = run_kinds()
    for kind in kinds:
        files, folders = table[kind]
        for name in files + folders:
            f = p / name
            if f.is_symlink() or (f.exists() and not f.is_dir()):
                f.unlink()
            elif f.is_dir() and name in folders:
                shutil.rmtree(f)
            else:
                continue
            removed.append(f)
    return removed


def remove_other_runs(folder: str | os.PathLike, keep: str) -> list[Path]:
    """For ``--force``: remove the files of every kind of run ``folder`` holds (:func:`kinds_in`)
    other than ``keep``, so a folder never holds two runs and ``aseq eval --policy DIR`` plays
    the run written there last."""
    return remove_run_files(folder, [k for k in kinds_in(folder) if k != keep])


def replace_run(folder: str | os.PathLike, kind: str) -> list[Path]:
    """For ``--force`` before a run of ``kind`` is written into an existing ``folder``: its own
    kind's earlier files and those of any other run there are removed."""
    return remove_run_files(folder, [kind]) + remove_other_runs(folder, keep=kind)


# ----------------------------------------------------------------------------
# the checks
# ----------------------------------------------------------------------------

def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def _refuse_special(flag: str, p: Path) -> None:
    kind = special_kind(p)
    if kind == "a symbolic link":
        raise OutputPathError(f"{flag} {_q(p)} is a symbolic link; outputs are never written through a link "
                              f"(name the file itself, or another path)")
    if kind is not None and kind != "a folder":
        raise OutputPathError(f"{flag} {_q(p)} is {kind}, not a regular file; outputs are regular files only")


def check_file_output(path: str | os.PathLike, *, flag: str = "--out", force: bool = False,
                      inputs: Sequence[Output] = ()) -> Path:
    """Raise :class:`OutputPathError` (or :class:`aseq_marl.runs.RunError`) unless ``path`` may
    be written as a file output of a command whose inputs are ``inputs``; the rules are the
    module docstring's. Nothing is created."""
    from aseq_marl.runs import check_out_path
    p = Path(path)
    if str(path).strip() and "\x00" not in str(path):
        _refuse_special(flag, p)
    check_out_path(p, what=flag, directory=False)  # empty, a folder, a file among its parents, not writable
    for in_flag, in_path in inputs:
        if in_path is not None and _same_file(p, Path(in_path)):
            raise OutputPathError(f"{flag} {_q(p)} is the command's input {in_flag} {_q(in_path)}; "
                                  f"an output never replaces an input")
    if p.name in run_file_names() and is_run_folder(p.parent):
        raise OutputPathError(f"{flag} {_q(p)} is a file of the run in {_q(p.parent)}; outputs never replace "
                              f"a run's own files, even with --force (choose another path)")
    if p.exists():
        what = DATA_SUFFIXES.get(p.suffix.lower())
        if what is not None:
            raise OutputPathError(f"{flag} {_q(p)} is {what} ({p.suffix}); a command's output never replaces one, "
                                  f"even with --force (choose another path)")
        if not force:
            raise OutputPathError(f"{flag} {_q(p)} already exists; pass --force to replace it, or choose another path")
    return p


def check_file_outputs(outputs: Sequence[Output], *, force: bool = False, inputs: Sequence[Output] = ()) -> list[Path]:
    """:func:`check_file_output` of every ``(flag, path)`` of one command (an output and its
    sidecars), which must also be distinct files."""
    checked = []
    for flag, path in outputs:
        p = check_file_output(path, flag=flag, force=force, inputs=inputs)
        for other_flag, other in checked:
            if _same_file(p, other):
                raise OutputPathError(f"{flag} {_q(p)} is also {other_flag}; each output needs a file of its own")
        checked.append((flag, p))
    return [p for _, p in checked]


def check_output_folder(folder: str | os.PathLike, names: Iterable[str], *, flag: str = "--out",
                        force: bool = False) -> Path:
    """A folder output whose command writes the files ``names`` in it (``aseq compare``):
    the folder as :func:`aseq_marl.runs.check_out_path`, each named file as a file output
    (:func:`check_file_output`: a link or special file refused, a run's own file refused,
    an existing one only with ``force``)."""
    from aseq_marl.runs import check_out_path
    p = check_out_path(folder, what=flag)  # a folder (a link to one is fine), not a file, FIFO or device
    for name in names:
        check_file_output(p / name, flag=flag, force=force)
    return p


def check_record_folder(folder: str | os.PathLike, *, flag: str = "--record", force: bool = False) -> Path:
    """The folder of a command's recordings (``aseq eval --record``): new or empty, or with
    ``force`` one that already holds files (same-named recordings are replaced); a recording
    or blueprint there that is a link or a special file is refused even with ``force``."""
    from aseq_marl.runs import check_out_path
    p = check_out_path(folder, what=flag)  # a folder (a link to one is fine), not a file, FIFO or device
    if p.is_dir():
        entries = list(p.iterdir())
        if entries and not force:
            raise OutputPathError(f"{flag} {_q(p)} already holds files; pass --force to write recordings among "
                                  f"them (same-named ones are replaced), or choose a new folder")
        for e in entries:
            if e.suffix in (".rrd", ".rbl"):
                _refuse_special(flag, e)
    return p


def check_run_output(folder: str | os.PathLike, *, force: bool = False) -> Path:
    """A run folder to train into (``aseq baselines train``), as ``aseq train``'s
    (:func:`aseq_marl.runs.check_run_folder`): new or empty, or any folder with ``force``
    (its earlier run is then replaced, :func:`replace_run`); a file, FIFO or device is
    refused. Nothing is created or removed."""
    from aseq_marl.runs import check_out_path
    p = check_out_path(folder)
    if p.is_dir() and any(p.iterdir()) and not force:
        held = " and ".join({"aseq": "an ASEQ run", "baseline": "a baseline run"}[k] for k in kinds_in(p))
        raise OutputPathError(f"--out {_q(p)} already holds files{f' ({held})' if held else ''}; pass --force "
                              f"to replace its run, or choose a new folder")
    return p


def check_new_folder(folder: str | os.PathLike, *, flag: str = "--out") -> Path:
    """A folder output that must be new or empty (``aseq generalize``): its runs and reports
    are never mixed with an earlier experiment's."""
    from aseq_marl.runs import check_out_path
    p = check_out_path(folder, what=flag)
    if p.is_dir() and any(p.iterdir()):
        raise OutputPathError(f"{flag} {_q(p)} already holds files; choose a new or empty folder")
    return p
