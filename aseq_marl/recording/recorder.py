"""Writing recordings: :func:`record_episode` (a finished log) and :class:`EpisodeRecorder` (while it runs).

File names are checked to stay inside their folder (:func:`recording_path`). A write that fails in
rerun's encoder or file sink (a full disk, a quota: rerun raises ``RuntimeError: Failed to encode
LogMsg``) removes its temporary file and raises :class:`RecordingWriteError`, an ``OSError`` naming
the recording."""

from __future__ import annotations

import math
import os
import time
import uuid
import warnings
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import rerun as rr

from aseq_marl.episode import PART_COLUMNS, EpisodeLog
from aseq_marl.recording.scene import TRAIL_STEPS, TTC_PLOT_CAP_S
from aseq_marl.recording.writer import BLUEPRINT_MODES, EpisodeWriter, send_blueprint, write_shared_blueprint
from envs.world import AGENTS


def record_episode(log: EpisodeLog, world, path: str | os.PathLike, *, application_id: str = "aseq_marl",
                   recording_name: str | None = None, accelerations: Mapping[str, tuple] | None = None,
                   trail_steps: int = TRAIL_STEPS, ttc_cap_s: float = TTC_PLOT_CAP_S,
                   events: Iterable[tuple[int, str, str]] = (), bimatrix_table: bool = False,
                   blueprint: bool | str = True) -> Path:
    """Write one episode as a complete rerun recording (``.rrd``).

    Parameters
    ----------
    log : the episode (:func:`aseq_marl.episode.run_episode`)
    world : the :class:`envs.world.IntersectionWorld` it ran in (an env with a
        ``world`` attribute is accepted too)
    path : the file to write; its folder is created. It is written under a
        temporary name in the same folder and moved into place with
        ``os.replace`` once the stream is closed (footer written), so the final
        name never holds a partial file; if writing fails the temporary file
        is removed and the error propagates.
    application_id : rerun application id (the viewer keeps one blueprint per id)
    recording_name : shown by the viewer; default ``"<scenario> <file stem>"``
    accelerations : ``{agent: accelerations of its action indices}`` (m/s^2),
        the Q-value bars' abscissa and the bimatrix axes; default ``world.accelerations``
    trail_steps : states in each vehicle's trail
    ttc_cap_s : the TTC plot is capped here (s); an infinite TTC is drawn at the cap
    events : extra text events ``(step, level, text)``, level one of rerun's
        ``CRITICAL ERROR WARN INFO DEBUG TRACE``
    bimatrix_table : also write each step's bimatrix as a markdown table in
        ``game/<a>/summary`` (about 0.3 ms a step for 10 x 10 actions, so off
        by default; the tensor views show the same matrices)
    blueprint : the viewer's layout. ``True`` or ``"embedded"``: in the file, which opens
        with it alone. ``"shared"``: in a ``.rbl`` beside the file, one per layout and
        folder (:func:`aseq_marl.recording.writer.write_shared_blueprint`), named in the
        file's ``meta`` (``blueprint``); ``aseq replay`` opens the two together, and so
        does ``rerun FILE.rrd LAYOUT.rbl`` (rerun pairs a blueprint with every recording
        of its application id). For folders of many episodes: the blueprint is about a
        quarter of a short episode's file cost (docs/benchmarks.md, "Recording cost").
        ``False`` or ``"none"``: no blueprint (the viewer's own layout).

    Policy diagnostics (``log.extras``) that cannot be recorded (wrong shape
    or type) are left out with an ``ERROR`` event "could not record ..." and
    a ``RuntimeWarning``; the rest of the recording is still written.

    Returns
    -------
    The path written.
    """
    world = getattr(world, "world", world)
    mode = _blueprint_mode(blueprint)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    accelerations = dict(accelerations) if accelerations is not None else {}
    for a in AGENTS:
        accelerations.setdefault(a, tuple(world.accelerations[a]))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    # the recording's properties (name, start time) go out with the writer's static chunk: one
    # chunk where ``send_properties`` and ``send_recording_name`` would make two
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4(), send_properties=False)
    try:
        try:
            rec.save(tmp)
            writer = EpisodeWriter(rec, log, world, accelerations, trail_steps=trail_steps, ttc_cap_s=ttc_cap_s,
                                   events=events, bimatrix_table=bimatrix_table, blueprint=mode,
                                   application_id=application_id)
            writer.properties(recording_name or f"{log.scenario} {path.stem}", time.time_ns())
            writer.write()
            if mode == "embedded":
                send_blueprint(rec, application_id, writer.layout())
            elif mode == "shared":
                write_shared_blueprint(path.parent, application_id, writer.layout())
        finally:
            # closing the file sink writes the footer (and flushes everything sent)
            rec.disconnect()
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, RuntimeError):
            raise write_failure(path, exc) from exc
        raise
    return path


class RecordingWriteError(OSError):
    """A recording could not be written (rerun's encoder or file sink failed, most often on a
    full disk or an exhausted quota); its temporary file was removed, no partial ``.rrd`` is left."""


def write_failure(path: str | os.PathLike, exc: BaseException) -> RecordingWriteError:
    """The :class:`RecordingWriteError` for rerun's ``exc`` while writing ``path``: one line
    naming the file and rerun's message, with the free space where it is small."""
    import shutil
    text = " ".join(str(exc).split()) or type(exc).__name__
    try:
        free = shutil.disk_usage(Path(path).parent).free
    except OSError:
        free = None
    hint = (f"only {free} bytes free on its file system" if free is not None and free < (1 << 20)
            else "a full disk or quota is the usual cause")
    return RecordingWriteError(f"cannot write recording {str(path)!r}: rerun: {text} ({hint})")


def _blueprint_mode(blueprint) -> str:
    if blueprint is True or blueprint is False:
        return "embedded" if blueprint else "none"
    if blueprint in BLUEPRINT_MODES:
        return blueprint
    raise ValueError(f"blueprint must be True, False, 'embedded', 'shared' or 'none', got {blueprint!r}")


class EpisodeRecorder:
    """Records an episode while it runs, and writes a complete file even if it raises.

    Pass :meth:`on_step` as ``run_episode``'s ``on_step`` and give the finished
    log to :meth:`finish`; if the block raises first, whatever was collected
    is recorded with an ``exception`` event (level ERROR) and the exception
    propagates::

        with EpisodeRecorder(path, env, policies) as rec:
            log = run_episode(env, policies, on_step=rec.on_step)
            rec.finish(log)

    Parameters
    ----------
    path : the ``.rrd`` file to write (see :func:`record_episode`)
    env : the parallel intersection env the episode runs in (its state is
        read after each step)
    policies : ``{agent: policy}``; their ``diagnostics`` are collected each
        step like ``run_episode`` does (optional)
    **record_kwargs : passed to :func:`record_episode`
    """

    def __init__(self, path: str | os.PathLike, env, policies: Mapping[str, Any] | None = None, **record_kwargs):
        self.path = Path(path)
        self.env = env
        self.policies = dict(policies or {})
        self.record_kwargs = record_kwargs
        self.written: Path | None = None
        self._rows: list[dict] = []
        self._initial: dict | None = None

    def __enter__(self) -> EpisodeRecorder:
        return self

    def on_step(self, step: Mapping[str, Any]) -> None:
        """Collect one step (the dict ``run_episode`` passes to ``on_step``)."""
        env = self.env
        if self._initial is None:
            self._initial = self._initial_snapshot()
        infos, rewards, actions = step.get("infos", {}), step.get("rewards", {}), step.get("actions", {})
        row = {"time_s": float(env.time_s), "collided": bool(env.collided), "agents": list(env.agents),
               "state": {a: self._pose(a, env.vehicles[a]) for a in AGENTS},
               "parts": {a: {c: float(rewards[a]) if c == "reward" and a in rewards else
                             float(infos[a][c]) if a in infos and c in infos[a] else math.nan for c in PART_COLUMNS}
                         for a in AGENTS},
               "actions": {a: int(actions.get(a, -1)) for a in AGENTS},
               "cleared": {a: bool(infos[a].get("cleared", False)) if a in infos else False for a in AGENTS},
               "extras": {}}
        for a in actions:
            pol = self.policies.get(a)
            for k, v in (getattr(pol, "diagnostics", None) or {}).items():
                row["extras"][f"{a}/{k}"] = v
        self._rows.append(row)

    def finish(self, log: EpisodeLog) -> Path:
        """Record the complete log (supersedes what :meth:`on_step` collected)."""
        self.written = record_episode(log, self.env.world, self.path, **self.record_kwargs)
        return self.written

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self.written is not None:
            return False
        events = list(self.record_kwargs.pop("events", ()))
        log = self.partial_log()
        if exc is not None:
            events.append((log.steps, "ERROR", f"exception: {exc_type.__name__}: {exc}"))
        try:
            self.written = record_episode(log, self.env.world, self.path, events=events, **self.record_kwargs)
        except Exception as rec_exc:  # noqa: BLE001 - never mask the episode's own exception
            if exc is None:
                raise
            warnings.warn(f"could not record the failed episode to {self.path}: {rec_exc}", RuntimeWarning,
                          stacklevel=2)
        return False

    # -- building a log from what was collected -------------------------------

    def _pose(self, agent: str, st) -> dict:
        x, y, h = self.env.world.pose(agent, st.s)
        return {"x": x, "y": y, "heading": h, "s": st.s, "speed": st.v, "accel": st.a}

    def _initial_snapshot(self) -> dict | None:
        env = self.env
        sc = getattr(env, "scenario", None)
        if sc is not None:
            try:
                return {a: self._pose(a, env.world.initial_state(a, getattr(sc, a).distance_to_conflict_m,
                                                                 getattr(sc, a).speed_mps, getattr(sc, a).accel_mps2))
                        for a in AGENTS}
            except (AttributeError, ValueError):
                pass
        return None

    def partial_log(self) -> EpisodeLog:
        """An :class:`EpisodeLog` of the steps collected so far."""
        env = self.env
        init = self._initial
        if init is None and getattr(env, "vehicles", None) and all(a in env.vehicles for a in AGENTS):
            init = {a: self._pose(a, env.vehicles[a]) for a in AGENTS}  # reset, but no step taken
        rows = self._rows
        if init is None:
            init = rows[0]["state"] if rows else {a: {c: 0.0 for c in ("x", "y", "heading", "s", "speed", "accel")}
                                                  for a in AGENTS}
        vehicles = {}
        for a in AGENTS:
            cols = {c: [init[a][c]] + [r["state"][a][c] for r in rows] for c in init[a]}
            cols["alive"] = [1.0] + [1.0 if a in r["agents"] else 0.0 for r in rows]
            for c in PART_COLUMNS:
                cols[c] = [math.nan] + [r["parts"][a][c] for r in rows]
            vehicles[a] = {c: np.asarray(v, dtype=float) for c, v in cols.items()}
        keys = sorted({k for r in rows for k in r["extras"]})
        extras = {k: [r["extras"].get(k) for r in rows] for k in keys}
        cleared = {a: next((r["time_s"] for r in rows if r["cleared"][a]), None) for a in AGENTS}
        collided = bool(rows and rows[-1]["collided"])
        ended = bool(rows) and not rows[-1]["agents"]
        truncated = ended and not collided and any(cleared[a] is None for a in AGENTS)
        sc = getattr(env, "scenario", None)
        return EpisodeLog(
            scenario=getattr(sc, "name", "episode"), dt_s=float(env.config.world.dt_s),
            time_s=np.asarray([0.0] + [r["time_s"] for r in rows]), vehicles=vehicles,
            actions={a: np.asarray([r["actions"][a] for r in rows], dtype=int) for a in AGENTS},
            collided=collided, collision_time_s=rows[-1]["time_s"] if collided else None,
            cleared_time_s=cleared, truncated=truncated, extras=extras)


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
