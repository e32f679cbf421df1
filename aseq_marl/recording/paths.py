"""File names of recordings, kept inside their folder (defence in depth).

Scenario names are checked where scenarios are parsed (:func:`envs.scenarios.check_name`),
but a name can also come from code (a ``Scenario`` built by hand, an episode label);
:func:`recording_path` refuses any name whose file would resolve outside the folder.
"""

from __future__ import annotations

import os
from pathlib import Path


class RecordingPathError(ValueError):
    """A recording's file name would leave its folder or is not a plain name."""


def recording_path(directory: str | os.PathLike, name: str, suffix: str = ".rrd") -> Path:
    """``directory / (name + suffix)``, or :class:`RecordingPathError` if ``name`` is empty,
    holds a separator, NUL or control character, is ``.``/``..``, or the resolved path
    (symbolic links followed) is not directly inside the resolved ``directory``."""
    if not isinstance(name, str) or not name or name in (".", ".."):
        raise RecordingPathError(f"recording name {name!r} is not a plain file name")
    if any(c in "/\\" or ord(c) < 0x20 or ord(c) == 0x7F for c in name):
        raise RecordingPathError(f"recording name {name!r} holds a path separator or control character")
    root = Path(directory).resolve()
    path = (root / f"{name}{suffix}").resolve()
    if path.parent != root:
        raise RecordingPathError(f"recording {name!r} would be written outside {str(root)!r}")
    return Path(directory) / f"{name}{suffix}"
