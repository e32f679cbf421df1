"""Atomic file writes, for every layer: a reader sees the old file or the new one, never half of one.

The data goes to a temporary file in the same folder, is flushed and fsynced, gets the
mode ``open()`` would have given it (``mkstemp`` makes 0600), and replaces the target
with ``os.replace``. Temporaries are named ``<name>.<random>.tmp``; a killed writer leaves
at most one, which :func:`aseq_marl.runs.clean_stale_temps` removes from a run folder.

The writers only ever replace a regular file: a symbolic link, a FIFO, a socket, a device
or a folder at the target's name is refused (:class:`OutputPathError`), so a write never
turns ``/dev/null`` or a named pipe into a regular file, and never replaces a link.
:func:`create_stream` opens a file that is written as work goes on (the per-episode lines
of ``aseq eval``) under the same rule, created afresh, never through a link. Which paths a
command may write at all is decided before it starts, by :mod:`aseq_marl.outputs`.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path
from typing import IO


class OutputPathError(ValueError):
    """An output path names something that must not be replaced: a link, a special file, a
    folder, an input or a run's own file, or an existing file without ``--force``."""


_KINDS = ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISDIR, "a folder"))


def special_kind(path: str | os.PathLike) -> str | None:
    """What stands at ``path`` when it is not a regular file (``"a symbolic link"``,
    ``"a FIFO (named pipe)"``, ``"a socket"``, ``"a character device"``, ``"a block
    device"``, ``"a folder"``), read without following a final link; None for a regular
    file or nothing."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return None
    except NotADirectoryError:  # a parent is a file: nothing can stand here
        return None
    return next((what for test, what in _KINDS if test(mode)), None)


def check_replaceable(path: str | os.PathLike) -> Path:
    """Raise :class:`OutputPathError` unless ``path`` is missing or a regular file."""
    kind = special_kind(path)
    if kind is not None:
        raise OutputPathError(f"refusing to write {str(path)!r}: it is {kind}, not a regular file")
    return Path(path)


def default_file_mode() -> int:
    """The mode ``open(path, "w")`` gives a new file under the current umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; the folder must exist, and ``path`` must be
    missing or a regular file (:func:`check_replaceable`)."""
    path = check_replaceable(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def create_stream(path: str | os.PathLike) -> IO[str]:
    """A new text file at ``path`` for output written as work goes on (not atomic: a killed
    writer leaves what it wrote so far). An existing regular file there is removed first;
    anything else is refused (:func:`check_replaceable`). The file is created exclusively
    and without following a link (``O_EXCL | O_NOFOLLOW``), so nothing that appears at the
    name meanwhile is written through."""
    path = check_replaceable(path)
    path.unlink(missing_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags, 0o666)  # the umask applies, as for open(path, "w")
    return os.fdopen(fd, "w", encoding="utf-8")
