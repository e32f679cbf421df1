"""Files in and out, for every layer: bounded reads of user files, atomic writes.

**Reading.** Every file a user hands the project (configs, scenario and sweep files, ToM
model files, run metadata, the JSON inside checkpoints) is read through
:func:`read_bounded` and parsed by :func:`loads_json` / :func:`loads_toml`:

* a path that is not a regular file (a FIFO, ``/dev/zero``, a terminal, a socket, a folder)
  is refused with one line naming it, *before* anything is read from it (it is opened
  non-blocking, and only after ``stat`` says it is a regular file);
* a file larger than its kind's limit is refused without reading it: :data:`MAX_CONFIG_BYTES`
  (configs, sweep files, run metadata), :data:`MAX_MODEL_BYTES` (ToM model files),
  :data:`MAX_SCENARIO_FILE_BYTES` (scenario files);
* a key given twice in one JSON object or TOML table is an error naming the key
  (:class:`DuplicateKeyError`): parsers disagree on which one wins, so neither does.

The readers raise :class:`FileReadError` (a ``ValueError``), or the error class the caller
passes, so a config's problem stays a ``ConfigError`` and a scenario file's a
``ScenarioError``.

**Writing.** The data goes to a temporary file in the same folder, is flushed and fsynced,
gets the mode ``open()`` would have given it (``mkstemp`` makes 0600), and replaces the
target with ``os.replace``. Temporaries are named ``<name>.<random>.tmp``; a failed write
(a full disk: ``ENOSPC``, a quota: ``EDQUOT``) removes its temporary and raises the
``OSError`` with the target's name; a killed writer leaves at most one, which
:func:`aseq_marl.runs.clean_stale_temps` removes from a run folder.

The writers only ever replace a regular file: a symbolic link, a FIFO, a socket, a device
or a folder at the target's name is refused (:class:`OutputPathError`), so a write never
turns ``/dev/null`` or a named pipe into a regular file, and never replaces a link.
:func:`create_stream` opens a file that is written as work goes on (the per-episode lines
of ``aseq eval``) under the same rule, created afresh, never through a link. Which paths a
command may write at all is decided before it starts, by :mod:`aseq_marl.outputs`.
"""

from __future__ import annotations

import json
import os
import re
import stat
import tempfile
import tomllib
from pathlib import Path
from typing import IO, Any, Callable

MIB = 1 << 20

MAX_CONFIG_BYTES = 4 * MIB
"""Largest config file read (JSON configs, sweep files, run metadata such as ``config.json`` and
``baseline.json``): a full agent config with its run's environment is about 12 KB, so 4 MiB is
hundreds of times any real one and still parses in well under a second."""

MAX_MODEL_BYTES = 64 * MIB
"""Largest ToM model file read: the default network is about 8 KB; the largest the config's
bounds allow (256 edges per evidence node) holds a few MB of conditional probabilities."""

MAX_SCENARIO_FILE_BYTES = 64 * MIB
"""Largest scenario file read: a duel scenario takes about 340 bytes of TOML, so 64 MiB holds
about 200,000 of them (a 100,000-scenario file is 34 MB); parsing is about 0.1 ms and some
kilobytes of memory per scenario, so the largest file parses in about 20 s. Larger suites
are generated instead of read (``random:N:SEED``, :func:`envs.scenarios.suite_from_spec`)."""


class FileReadError(ValueError):
    """A user file cannot be read: not a regular file, too large, or a duplicate key."""


class DuplicateKeyError(ValueError):
    """A JSON object or TOML table gives one key twice; the message names the key."""


_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str:
    """What a non-regular file is, in words."""
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _size(n: int) -> str:
    return f"{n / MIB:.1f} MiB" if n >= MIB else f"{n} bytes"


def check_regular_file(path: str | os.PathLike, what: str = "file", error: type[Exception] = FileReadError) -> Path:
    """``path`` if it is a regular file (symbolic links followed); ``error`` naming it when it is
    a FIFO, a device, a socket or a folder. ``OSError`` (e.g. ``FileNotFoundError``) when it
    cannot be looked at. Nothing is opened."""
    p = Path(path)
    mode = os.stat(p).st_mode
    if not stat.S_ISREG(mode):
        raise error(f"{what} {str(p)!r} is {_kind(mode)}, not a regular file; refusing to read it")
    return p


def read_bounded(path: str | os.PathLike, limit: int, what: str = "file",
                 error: type[Exception] = FileReadError) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them.

    ``error`` (naming ``what`` and the file) when it is not a regular file (checked before
    it is opened, and again on the open descriptor, which is opened non-blocking so a FIFO
    swapped in between cannot hang the read) or holds more than ``limit`` bytes (checked
    before reading, and while reading, for a file that grows). ``OSError`` when it cannot be
    opened (missing, no permission)."""
    p = check_regular_file(path, what, error)
    too_large = lambda n: error(f"{what} {str(p)!r} is {_size(n)}, more than the {_size(limit)} "  # noqa: E731
                                f"a {what} may hold")
    if os.stat(p).st_size > limit:
        raise too_large(os.stat(p).st_size)
    fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{what} {str(p)!r} is {_kind(st.st_mode)}, not a regular file; refusing to read it")
        chunks, n = [], 0
        while n <= limit:
            chunk = os.read(fd, min(limit + 1 - n, MIB))
            if not chunk:
                break
            chunks.append(chunk)
            n += len(chunk)
    finally:
        os.close(fd)
    if n > limit:
        raise too_large(n)
    return b"".join(chunks)


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``object_pairs_hook`` of :func:`loads_json`: a dict, or :class:`DuplicateKeyError`."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise DuplicateKeyError(f"duplicate key {key!r} (JSON parsers disagree on which value wins)")
        out[key] = value
    return out


def loads_json(text: str | bytes) -> Any:
    """``json.loads`` that refuses a key given twice in one object (:class:`DuplicateKeyError`);
    other errors as ``json.loads`` raises them (``JSONDecodeError``, ``RecursionError``)."""
    return json.loads(text, object_pairs_hook=_unique_pairs)


_TOML_DUPLICATE = re.compile(r"^(Cannot overwrite a value|Cannot declare .* twice|Duplicate inline table key)")
_TOML_WHERE = re.compile(r"\(at line (\d+), column \d+\)|\(at end of document\)")


def _toml_key(text: str, message: str) -> str | None:
    """The key a tomllib duplicate-key message is about, read from its line of ``text``."""
    named = re.search(r"Duplicate inline table key '([^']*)'|Cannot declare \((.*)\) twice", message)
    if named:
        return named.group(1) if named.group(1) is not None else ".".join(
            k.strip().strip("'\"") for k in named.group(2).split(",") if k.strip())
    where = _TOML_WHERE.search(message)
    lines = text.splitlines()
    if where is None or not lines:
        return None
    line = lines[int(where.group(1)) - 1] if where.group(1) else next(
        (ln for ln in reversed(lines) if ln.strip()), "")
    key = line.split("=", 1)[0].strip() if "=" in line else line.strip().strip("[]").strip()
    return key or None


def loads_toml(text: str) -> dict[str, Any]:
    """``tomllib.loads``, its duplicate-key errors (tomllib already refuses them, without naming
    the key) as :class:`DuplicateKeyError` naming the key and the line; other errors as tomllib
    raises them."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        if not _TOML_DUPLICATE.match(message):
            raise
        key = _toml_key(text, message)
        where = _TOML_WHERE.search(message)
        at = f" ({where.group(0)[1:-1]})" if where else ""
        raise DuplicateKeyError(f"duplicate key {key!r}{at}" if key else f"duplicate key{at}: {message}") from None


def read_json(path: str | os.PathLike, *, limit: int = MAX_CONFIG_BYTES, what: str = "config file",
              error: type[Exception] = FileReadError) -> Any:
    """The JSON document of the file ``path``, read by :func:`read_bounded`; ``error`` naming
    ``what`` and the file when it is not UTF-8 JSON, nests too deeply or repeats a key."""
    data = read_bounded(path, limit, what, error)
    name = f"{what} {str(path)!r}"
    try:
        return loads_json(data.decode("utf-8"))
    except DuplicateKeyError as exc:
        raise error(f"{name}: {exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{name} is not valid JSON: {exc}") from None
    except RecursionError:
        raise error(f"{name} is not valid JSON: nested too deeply") from None


class OutputPathError(ValueError):
    """An output path names something that must not be replaced: a link, a special file, a
    folder, an input or a run's own file, or an existing file without ``--force``."""


_OUT_KINDS = ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"),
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
    return next((what for test, what in _OUT_KINDS if test(mode)), None)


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
    """Write ``data`` to ``path`` atomically (:func:`atomic_write_via`, the data flushed and
    fsynced); the folder must exist, and ``path`` must be missing or a regular file
    (:func:`check_replaceable`)."""
    def write(tmp: Path) -> None:
        with os.fdopen(os.open(tmp, os.O_WRONLY | os.O_TRUNC), "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return atomic_write_via(path, write)


def atomic_write_via(path: str | os.PathLike, write: Callable[[Path], Any]) -> Path:
    """Atomically write ``path`` with a writer that takes a file name (e.g. ``fig.savefig``):
    ``write`` gets a temporary name in the same folder, which replaces ``path`` when it
    returns and is removed when it raises (the error then names ``path``); ``path`` must be
    missing or a regular file (:func:`check_replaceable`)."""
    path = check_replaceable(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:
            exc.filename = str(path)  # a full disk's ENOSPC from write() names no file: name the target
        raise
    return path


def save_figure(fig: Any, path: str | os.PathLike, **kwargs: Any) -> Path:
    """``fig.savefig(path, **kwargs)`` atomically (:func:`atomic_write_via`), in the format of
    ``path``'s suffix (``.png`` unless it says otherwise)."""
    fmt = Path(path).suffix.lstrip(".").lower() or "png"
    return atomic_write_via(path, lambda tmp: fig.savefig(tmp, format=fmt, **kwargs))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def create_stream(path: str | os.PathLike, *, binary: bool = False) -> IO:
    """A new text file at ``path`` for output written as work goes on (not atomic: a killed
    writer leaves what it wrote so far). An existing regular file there is removed first;
    anything else is refused (:func:`check_replaceable`). The file is created exclusively
    and without following a link (``O_EXCL | O_NOFOLLOW``), so nothing that appears at the
    name meanwhile is written through. ``binary``: an unbuffered byte stream."""
    path = check_replaceable(path)
    path.unlink(missing_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags, 0o666)  # the umask applies, as for open(path, "w")
    return os.fdopen(fd, "wb", buffering=0) if binary else os.fdopen(fd, "w", encoding="utf-8")
