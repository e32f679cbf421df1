"""``aseq replay PATH``: look at a recorded episode (GitHub issue #4).

Three ways, for three kinds of machine:

* default: the native rerun viewer (``rerun PATH``), which needs a display;
  without one it says so and suggests the other two;
* ``--web``: serves the web viewer and the recording on **127.0.0.1 only**
  (``rerun --serve-web --bind 127.0.0.1``) and prints the address to open; on
  a remote machine forward the two ports (``ssh -L 9090:127.0.0.1:9090 -L
  9876:127.0.0.1:9876 host``);
* ``--print``: a text summary (entities, rows, steps, duration, events), no
  display needed.

A file written with a shared blueprint (``aseq eval --record``: the layout in a ``.rbl``
beside the episodes, named in the file's ``meta``) is opened together with it
(:func:`shared_blueprint`).

The recordings are written by :mod:`aseq_marl.recording`. The CLI wiring
(argparse) lives in :mod:`aseq_marl.cli`; this module only provides
:func:`replay_main` and its helpers.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path
from urllib.parse import quote

LOCALHOST = "127.0.0.1"
"""the only address the web viewer is ever bound to"""
WEB_PORT = 9090
"""default HTTP port of the web viewer (rerun's default)"""
GRPC_PORT = 9876
"""default port of the gRPC server that feeds the web viewer (rerun's default)"""


def rerun_executable() -> list[str]:
    """The rerun CLI of this environment: the ``rerun`` script next to the
    running Python, else the one on ``PATH``, else ``python -m rerun``."""
    here = Path(sys.executable).with_name("rerun")
    if here.is_file() and os.access(here, os.X_OK):
        return [str(here)]
    found = shutil.which("rerun")
    if found:
        return [found]
    return [sys.executable, "-m", "rerun"]


def has_display() -> bool:
    """Can a native window open here? (On Linux: ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set.)"""
    if sys.platform.startswith("linux") or "bsd" in sys.platform:
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def _check_port(name: str, port: int) -> int:
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise ValueError(f"{name} must be an integer in [1, 65535], got {port!r}")
    return port


def web_address(port: int = WEB_PORT, grpc_port: int = GRPC_PORT) -> str:
    """The URL that opens the web viewer on the served recording."""
    proxy = f"rerun+http://{LOCALHOST}:{grpc_port}/proxy"
    return f"http://{LOCALHOST}:{port}/?url={quote(proxy, safe='')}"


def shared_blueprint(path: str | os.PathLike) -> Path | None:
    """The shared blueprint (``.rbl``) that a recording written with ``blueprint="shared"``
    names in its ``meta``, if it lies beside the file; else (an embedded blueprint, an
    unreadable file, a missing or oddly named ``.rbl``) ``None``."""
    from aseq_marl.recording import read_recording

    p = Path(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            value = read_recording(p).get("meta").static.get("blueprint")
    except Exception:  # noqa: BLE001 - no blueprint to add; the viewer reports a damaged file itself
        return None
    name = value[0] if isinstance(value, list) and len(value) == 1 else value
    if not isinstance(name, str) or not name.endswith(".rbl") or Path(name).name != name:
        return None  # "embedded", "none", or a name that would leave the folder
    side = p.parent / name
    return side if side.is_file() else None


def viewer_command(path: str | os.PathLike, *, web: bool = False, port: int = WEB_PORT,
                   grpc_port: int = GRPC_PORT, blueprint: str | os.PathLike | None = None) -> list[str]:
    """The rerun command line that shows ``path`` (with the ``blueprint`` file, when given:
    rerun applies it to every recording of its application id).

    ``web=False``: the native viewer. ``web=True``: the web viewer on
    ``http://127.0.0.1:<port>`` and its gRPC server on ``127.0.0.1:<grpc_port>``,
    both bound to 127.0.0.1 (``--bind``), no browser opened.
    """
    cmd = rerun_executable()
    if web:
        cmd += ["--serve-web", "--bind", LOCALHOST, "--web-viewer-port", str(_check_port("port", port)),
                "--port", str(_check_port("grpc_port", grpc_port))]
    return cmd + [str(path)] + ([str(blueprint)] if blueprint is not None else [])


def replay_main(path: str, web: bool = False, print_summary: bool = False, port: int = WEB_PORT, *,
                grpc_port: int = GRPC_PORT) -> int:
    """Entry point of ``aseq replay PATH [--web] [--print] [--port N]``.

    Parameters
    ----------
    path : an ``.rrd`` file written by :func:`aseq_marl.recording.record_episode`
    web : serve the web viewer on 127.0.0.1 and print its address; runs until Ctrl-C
    print_summary : print :func:`aseq_marl.recording.summarize_recording` as
        text; alone it opens no viewer (with ``web`` it prints, then serves)
    port : HTTP port of the web viewer
    grpc_port : port of the gRPC server that serves the recording to the web viewer

    Returns
    -------
    The process exit status: 0 on success, 1 when no viewer can run (no
    display, rerun missing), 2 for a bad argument (missing, damaged or foreign
    file, bad port). Every failure is one line on stderr.
    """
    p = Path(path)
    if p.is_dir():
        print(f"aseq replay: {path} is a folder, expected an .rrd file", file=sys.stderr)
        return 2
    if not p.exists():
        print(f"aseq replay: no such recording: {path}", file=sys.stderr)
        return 2
    from aseq_marl.model.files import check_regular_file
    try:
        check_regular_file(p, "recording")  # a FIFO or a device: refused unread
    except ValueError as exc:
        print(f"aseq replay: {exc}", file=sys.stderr)
        return 2
    if web:
        try:
            _check_port("port", port)
            _check_port("grpc_port", grpc_port)
        except ValueError as exc:
            print(f"aseq replay: {exc}", file=sys.stderr)
            return 2
        if port == grpc_port:
            print(f"aseq replay: port and grpc_port must differ (both {port})", file=sys.stderr)
            return 2
    if print_summary:
        from aseq_marl.recording import format_summary, summarize_recording

        try:
            with warnings.catch_warnings():  # rerun warns (two lines on stderr) about truncated or legacy files
                warnings.simplefilter("ignore")
                summary = summarize_recording(p)
        except Exception as exc:  # noqa: BLE001 - a damaged or foreign file: say so, exit non-zero
            text = " ".join(f"{type(exc).__name__}: {exc}".split())
            print(f"aseq replay: cannot read {path}: {text}", file=sys.stderr)
            return 2
        print(format_summary(summary))
        if not web:
            return 0
    if web:
        print(f"Serving {p} to the web viewer at {web_address(port, grpc_port)}\n"
              f"(bound to {LOCALHOST} only; Ctrl-C to stop)", flush=True)
        return _run(viewer_command(p, web=True, port=port, grpc_port=grpc_port, blueprint=shared_blueprint(p)))
    if not has_display():
        print("aseq replay: no display (DISPLAY / WAYLAND_DISPLAY unset), so the native viewer cannot open; "
              f"--web serves the web viewer on {LOCALHOST}, --print summarizes the recording in the terminal",
              file=sys.stderr)
        return 1
    return _run(viewer_command(p, blueprint=shared_blueprint(p)))


def _run(cmd: list[str]) -> int:
    try:
        proc = subprocess.Popen(cmd)
    except OSError as exc:
        print(f"aseq replay: cannot start the rerun viewer ({' '.join(cmd)}): {exc}", file=sys.stderr)
        return 1
    try:
        return proc.wait()
    except KeyboardInterrupt:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        return 0
