"""Rerun recordings of traffic episodes: any number of vehicles at one junction.

:func:`record_traffic_episode` turns the log of a traffic episode
(:func:`aseq_marl.episode.run_traffic_episode` on a :class:`envs.traffic.TrafficEnv`) into one
``.rrd`` file that opens alone in the rerun viewer, with its layout embedded::

    from aseq_marl.episode import run_traffic_episode
    from aseq_marl.recording import record_traffic_episode

    log = run_traffic_episode(env, {"ego": policy}, seed=0)
    record_traffic_episode(log, env, "logs/traffic/episode_0000.rrd")

Open it with ``rerun logs/traffic/episode_0000.rrd`` (or ``aseq replay FILE``; ``aseq replay
FILE --print`` summarises it in the terminal: entities, steps, vehicles, collisions and the
other events).

What is drawn
-------------
The map view (2-D, north up) shows the junction: every route's centre line, faint, and the
outline of the intersection box (the ring's outer edge and its central island at a
roundabout). Each vehicle is drawn over time as its oriented footprint (4.5 m x 1.8 m unless
the env's configs or ``sizes`` say otherwise) with its trail and a heading arrow labelled
``name [role] route behaviour``, and its own route is drawn over the map in its role's colour:
ego blue, target red, traffic green (each traffic vehicle a slightly different shade in the
plots). A collision is a marker at the place (midway between the two vehicles, labelled with
both names) from its step on, and a text event. The time-series views show each vehicle's
speed and, when the log's ``extras`` hold beliefs about targets, the believer's belief about
each target; the event log lists collisions, vehicles clearing the junction and a time-out.

Timelines are those of duel recordings (:mod:`aseq_marl.recording`): ``step`` (0 is the
initial state, ``k`` the state after the ``k``-th env step) and ``sim_time`` (the log's
``time_s``). A per-step diagnostic ``extras[key][i]`` is logged at step ``i + 1``.

=================================  ============  ================================================
entity                             archetype     content
=================================  ============  ================================================
``meta``                           AnyValues,    (static) ``kind = "traffic"``, scenario, dt, steps,
                                   TextDocument  outcome, the vehicles' names, roles, routes and
                                                 behaviours (aligned lists), the number of
                                                 collisions; the same as a markdown table
``world/map``                      LineStrips2D  (static) every route's centre line, then the box
                                                 (or ring and island) outline
``world/routes/<name>``            LineStrips2D  (static) the vehicle's route, in its role's colour
``world/vehicles/<name>``          LineStrips2D  a row for every state of the log (``steps + 1``):
                                   + Arrows2D    the closed footprint outline and the trail (the
                                                 last ``trail_steps`` centre positions); the
                                                 heading arrow, labelled ``name [role] route
                                                 behaviour``. Empty once the vehicle has left the
                                                 map (the viewer then draws nothing)
``world/collisions``               Points2D      at each step with a collision: one marker per
                                                 colliding pair, labelled ``a x b``
``plots/speed/<name>``             Scalars       speed (m/s) while on the map (series ``<name>``)
``plots/belief/<agent>/<target>``  Scalars       ``<agent>``'s belief about ``<target>`` (below)
``events``                         TextLog       ``collision: a and b`` (ERROR), ``<name> clears
                                                 the junction`` (INFO), ``time-out`` (WARN)
=================================  ============  ================================================

Beliefs are read from ``log.extras``: ``<agent>/belief/<target>`` (a number per step) is
``<agent>``'s belief about ``<target>``; ``<agent>/p_malicious`` is a number per step about
the episode's one target (named ``target`` when there are several), or a mapping ``{target:
number}`` per step; where both name the same pair, ``belief/<target>`` is recorded. Missing values (``None``, NaN) are left out; a value of any other type
makes :func:`record_traffic_episode` raise ``TypeError`` naming the key.

A name that is not a plain entity-path part (a space, ``/``, ``:``) is escaped as rerun does
(``rr.escape_entity_path_part``). Coordinates follow the duel recordings: 2-D entities are stored with y negated
(:func:`aseq_marl.recording.scene.screen`) so that the map shows north up.

The file is written under a temporary name in the target folder and moved into place once the
stream is closed, so the final name never holds a partial file. The folder must exist; a path
that is a folder, or whose folder is missing or is a file, is refused before anything is
written.
"""

from __future__ import annotations

import errno
import math
import os
import uuid
from pathlib import Path
from typing import Mapping

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from aseq_marl.recording.scene import SIM_TIME, STEP, TRAIL_STEPS, outlines, screen

ROLE_COLORS = {
    "ego": (40, 110, 230),
    "target": (225, 50, 50),
    "traffic": (60, 170, 90),
}
"""RGB colour of each role (ego and target match the duel recordings)"""
MAP_COLOR = (150, 150, 150, 90)
"""the routes' centre lines on the map: faint grey"""
BOX_COLOR = (140, 140, 150, 255)
"""the intersection box / ring outline"""
COLLISION_COLOR = (255, 230, 0)
DEFAULT_SIZE_M = (4.5, 1.8)
"""a vehicle's footprint ``(length, width)`` (m) when neither ``sizes`` nor the env give one"""
HEADING_LOOKAHEAD_S = 0.5
"""the heading arrow reaches this far ahead of the front bumper at the current speed (s)"""
VIEW_MARGIN_M = 8.0
"""the map view frames everything the vehicles covered, plus this margin (m)"""
DUEL_ROUTES = {"ego": "S:straight", "target": "N:left"}
"""the routes of a two-vehicle log without ``routes`` (the duel's)"""


def record_traffic_episode(log, junction, path: str | os.PathLike, *, application_id: str = "aseq_marl",
                           recording_name: str | None = None,
                           sizes: Mapping[str, tuple[float, float]] | None = None,
                           trail_steps: int = TRAIL_STEPS) -> Path:
    """Write a traffic episode as a rerun recording (``.rrd``) with an embedded layout.

    Parameters
    ----------
    log : an :class:`aseq_marl.episode.EpisodeLog` of any number of vehicles
        (:func:`aseq_marl.episode.run_traffic_episode`); a duel's log works too (ego and
        target on the duel's routes)
    junction : the :class:`envs.routes.Junction` it ran on, or the
        :class:`envs.traffic.TrafficEnv` (its ``junction``; the footprints then come from
        ``env.config.world.ego`` / ``.target`` and ``env.traffic.vehicle``; from a junction,
        the ego's and target's come from its ``cfg``)
    path : the file to write, in an existing folder (see the module docstring)
    application_id : rerun application id
    recording_name : shown by the viewer; default ``"<scenario> <file stem>"``
    sizes : footprints ``{vehicle name or role: (length_m, width_m)}``; a vehicle's name wins
        over its role, and either over the env's configs (default 4.5 m x 1.8 m)
    trail_steps : states in each vehicle's trail

    Returns
    -------
    The path written.

    Raises
    ------
    IsADirectoryError : ``path`` is a folder
    FileNotFoundError : its folder does not exist
    NotADirectoryError : its folder is a file
    TypeError : a belief in ``log.extras`` is not a number (or a mapping of numbers)
    """
    path = _checked_path(path)
    junction_obj = getattr(junction, "junction", junction)
    if not callable(getattr(junction_obj, "path", None)):
        raise TypeError(f"junction must be an envs.routes.Junction or a TrafficEnv, got {type(junction).__name__}")
    if trail_steps < 1:
        raise ValueError(f"trail_steps must be at least 1, got {trail_steps}")
    scene = _Scene(log, junction_obj, _sizes(log, junction, sizes), trail_steps)
    beliefs = belief_series(log)  # checked before anything is written
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    try:
        try:
            rec.save(tmp, default_blueprint=scene.blueprint(bool(beliefs)))
            rec.send_recording_name(recording_name or f"{log.scenario} {path.stem}")
            scene.write(rec, beliefs)
        finally:
            rec.disconnect()  # closes the file: footer written, everything flushed
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, RuntimeError):  # rerun's encoder or file sink (a full disk): one line naming the file
            from aseq_marl.recording.recorder import write_failure
            raise write_failure(path, exc) from exc
        raise
    return path


def _part(name: str) -> str:
    """A vehicle's name as one entity-path part (rerun's escaping: ``a b`` is ``a\\ b``)."""
    return rr.escape_entity_path_part(str(name))


def _checked_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    if p.is_dir():
        raise IsADirectoryError(errno.EISDIR, "cannot record to a folder; give a file name such as "
                                              f"{str(p / 'episode.rrd')!r}", str(p))
    parent = p.parent
    if not parent.exists():
        raise FileNotFoundError(errno.ENOENT, "the recording's folder does not exist (create it first)", str(parent))
    if not parent.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "the recording's folder is not a folder", str(parent))
    return p


def _role(log, name: str) -> str:
    role = (getattr(log, "roles", None) or {}).get(name)
    if role:
        return role
    return name if name in ROLE_COLORS else "traffic"


def _route(log, name: str) -> str | None:
    route = (getattr(log, "routes", None) or {}).get(name)
    return route or DUEL_ROUTES.get(name)


def _sizes(log, junction, sizes) -> dict[str, tuple[float, float]]:
    """The footprint ``(length, width)`` of every vehicle of ``log``."""
    by_role: dict[str, tuple[float, float]] = {}
    world = getattr(getattr(junction, "config", None), "world", None) or getattr(junction, "cfg", None)
    for role in ("ego", "target"):
        vc = getattr(world, role, None)
        if vc is not None:
            by_role[role] = (float(vc.length_m), float(vc.width_m))
    vc = getattr(getattr(junction, "traffic", None), "vehicle", None)
    if vc is not None:
        by_role["traffic"] = (float(vc.length_m), float(vc.width_m))
    given = dict(sizes or {})
    out = {}
    for name in log.vehicles:
        role = _role(log, name)
        size = given.get(name, given.get(role, by_role.get(role, DEFAULT_SIZE_M)))
        length, width = (float(v) for v in size)
        if not (length > 0 and width > 0):
            raise ValueError(f"the footprint of {name!r} must be positive, got {size!r}")
        out[name] = (length, width)
    return out


def _shade(color: tuple, k: int) -> tuple:
    """The ``k``-th shade of a role's colour (traffic vehicles in the plots): alternately lighter
    and darker, never far from the role's colour."""
    f = (0.0, 0.25, -0.25, 0.45, -0.4)[k % 5]
    if f >= 0:
        return tuple(int(c + (255 - c) * f) for c in color)
    return tuple(int(c * (1 + f)) for c in color)


def _as_number(v, key: str, i: int) -> float:
    if v is None:
        return math.nan
    if isinstance(v, (bool, int, float, np.number, np.bool_)):
        return float(v)
    if isinstance(v, np.ndarray) and v.size == 1 and np.issubdtype(v.dtype, np.number):
        return float(v.reshape(()))
    raise TypeError(f"log.extras[{key!r}] at step {i + 1}: expected a number, got {type(v).__name__}")


def belief_series(log) -> dict[tuple[str, str], np.ndarray]:
    """The beliefs about targets in ``log.extras``: ``{(agent, target): values}``, one value per
    step (``len = log.steps``; NaN where missing). Keys read: ``<agent>/belief/<target>`` and
    ``<agent>/p_malicious`` (a number about the episode's one target, or ``{target: number}``)."""
    targets = [n for n in log.vehicles if _role(log, n) == "target"]
    out: dict[tuple[str, str], np.ndarray] = {}
    for key, col in (log.extras or {}).items():
        agent, _, rest = key.partition("/")
        if rest.startswith("belief/") and len(rest) > len("belief/"):
            target = rest[len("belief/"):]
            out[(agent, target)] = np.array([_as_number(v, key, i) for i, v in enumerate(col)], dtype=float)
        elif rest == "p_malicious":
            if any(isinstance(v, Mapping) for v in col):
                names = sorted({str(t) for v in col if isinstance(v, Mapping) for t in v})
                for t in names:
                    vals = [_as_number(v.get(t) if isinstance(v, Mapping) else v, key, i) for i, v in enumerate(col)]
                    out.setdefault((agent, t), np.array(vals, dtype=float))
            else:
                target = targets[0] if len(targets) == 1 else "target"
                out.setdefault((agent, target), np.array([_as_number(v, key, i) for i, v in enumerate(col)],
                                                         dtype=float))
    return out


class _Scene:
    """Everything one traffic recording draws, built from the log."""

    def __init__(self, log, junction, sizes: dict[str, tuple[float, float]], trail_steps: int):
        self.log, self.junction, self.sizes, self.trail_steps = log, junction, sizes, trail_steps
        self.names = list(log.vehicles)
        self.steps = np.arange(log.steps + 1)
        self.times = np.asarray(log.time_s, dtype=float)
        self.roles = {n: _role(log, n) for n in self.names}
        self.routes = {n: _route(log, n) for n in self.names}
        self.behaviors = {n: (getattr(log, "behaviors", None) or {}).get(n, "") for n in self.names}
        count: dict[str, int] = {}
        self.colors = {}
        for n in self.names:
            role = self.roles[n]
            k = count.get(role, 0)
            count[role] = k + 1
            self.colors[n] = _shade(ROLE_COLORS.get(role, ROLE_COLORS["traffic"]), k)

    # -- helpers ----------------------------------------------------------------

    def on_map(self, name: str) -> np.ndarray:
        alive = np.asarray(self.log.vehicles[name]["alive"], dtype=float) > 0.5
        return alive | np.concatenate([[True], alive[:-1]])

    def label(self, name: str) -> str:
        parts = [name, f"[{self.roles[name]}]"]
        if self.routes[name]:
            parts.append(self.routes[name])
        if self.behaviors[name]:
            parts.append(self.behaviors[name])
        return " ".join(parts)

    def step_of(self, t: float | None) -> int | None:
        if t is None or not np.isfinite(t) or len(self.times) == 0:
            return None
        return int(np.argmin(np.abs(self.times - float(t))))

    def index(self, rows: np.ndarray) -> list:
        return [rr.TimeColumn(STEP, sequence=self.steps[rows]), rr.TimeColumn(SIM_TIME, duration=self.times[rows])]

    def view_bounds(self) -> tuple[list[float], list[float]]:
        w = float(self.junction.half_box)
        xs, ys = [-w, w], [-w, w]
        for n in self.names:
            v, m = self.log.vehicles[n], self.on_map(n)
            x, y = np.asarray(v["x"])[m], np.asarray(v["y"])[m]
            x, y = x[np.isfinite(x)], y[np.isfinite(y)]
            if x.size:
                xs += [float(x.min()), float(x.max())]
            if y.size:
                ys += [float(y.min()), float(y.max())]
        half = max(max(map(abs, xs)), max(map(abs, ys))) + VIEW_MARGIN_M
        return [-half, half], [-half, half]

    def route_points(self, route: str) -> np.ndarray:
        p = self.junction.path(route)
        return p.points(max(2, int(math.ceil(p.length)) + 1))

    # -- the file -----------------------------------------------------------------

    def blueprint(self, beliefs: bool) -> rrb.Blueprint:
        x_range, y_range = self.view_bounds()
        plots = [rrb.TimeSeriesView(origin="plots/speed", name="speed (m/s)")]
        if beliefs:
            plots.append(rrb.TimeSeriesView(origin="plots/belief", name="belief about each target",
                                            axis_y=rrb.ScalarAxis(range=(-0.05, 1.05))))
        plots += [rrb.TextLogView(origin="events", name="events"),
                  rrb.TextDocumentView(origin="meta", name="vehicles")]
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial2DView(origin="world", name="map",
                                  visual_bounds=rrb.VisualBounds2D(x_range=x_range, y_range=y_range)),
                rrb.Vertical(*plots),
                column_shares=[3, 2]),
            collapse_panels=True)

    def write(self, rec: rr.RecordingStream, beliefs: Mapping[tuple[str, str], np.ndarray]) -> None:
        self.meta(rec)
        self.map(rec)
        for n in self.names:
            self.vehicle(rec, n)
            self.speed(rec, n)
        for (agent, target), values in beliefs.items():
            self.belief(rec, agent, target, values)
        self.collisions(rec)
        self.events(rec)

    def meta(self, rec: rr.RecordingStream) -> None:
        log = self.log
        outcome = "collision" if log.collisions or log.collided else "time-out" if log.truncated else "cleared"
        rec.log("meta", rr.AnyValues(
            kind="traffic", scenario=str(log.scenario), dt_s=float(log.dt_s), steps=int(log.steps), outcome=outcome,
            vehicles=self.names, roles=[self.roles[n] for n in self.names],
            routes=[self.routes[n] or "" for n in self.names], behaviors=[self.behaviors[n] for n in self.names],
            collisions=len(log.collisions)), static=True)
        rows = [f"| {n} | {self.roles[n]} | {self.routes[n] or ''} | {self.behaviors[n]} | "
                f"{self.sizes[n][0]:g} x {self.sizes[n][1]:g} |" for n in self.names]
        hits = [f"- t = {t:.2f} s: {a} and {b}" for t, a, b in log.collisions] or ["none"]
        text = "\n".join([f"# {log.scenario}", "", f"{log.steps} steps of {log.dt_s:g} s; outcome: {outcome}", "",
                          "| vehicle | role | route | behaviour | footprint (m) |", "|---|---|---|---|---|", *rows,
                          "", "## collisions", "", *hits])
        rec.log("meta", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)

    def map(self, rec: rr.RecordingStream) -> None:
        j = self.junction
        strips = [screen(self.route_points(r)) for r in sorted(j.routes)]
        colors = [MAP_COLOR] * len(strips)
        radii = [0.08] * len(strips)
        w = float(j.half_box)
        if getattr(j, "layout", "intersection") == "roundabout":
            theta = np.linspace(0.0, 2 * math.pi, 121)
            ring = np.stack([np.cos(theta), np.sin(theta)], axis=1)
            outlines_ = [w * ring]
            island = float(j.cfg.ring_radius_m) - float(j.cfg.lane_width_m) / 2
            if island > 0:
                outlines_.append(island * ring)
        else:
            outlines_ = [np.array([(-w, -w), (w, -w), (w, w), (-w, w), (-w, -w)])]
        strips += [screen(o) for o in outlines_]
        colors += [BOX_COLOR] * len(outlines_)
        radii += [0.12] * len(outlines_)
        rec.log("world/map", rr.LineStrips2D(strips, colors=colors, radii=radii, draw_order=0.0), static=True)
        for n in self.names:
            if self.routes[n]:
                rec.log(f"world/routes/{_part(n)}", rr.LineStrips2D([screen(self.route_points(self.routes[n]))],
                                                             colors=[(*self.colors[n], 110)], radii=[0.25],
                                                             draw_order=1.0), static=True)

    def vehicle(self, rec: rr.RecordingStream, name: str) -> None:
        v = self.log.vehicles[name]
        x, y, h, speed = (np.asarray(v[c], dtype=float) for c in ("x", "y", "heading", "speed"))
        shown = self.on_map(name) & np.isfinite(x) & np.isfinite(y) & np.isfinite(h)
        length, width = self.sizes[name]
        boxes = screen(outlines(x, y, h, length, width))
        centres = screen(np.stack([x, y], axis=1))
        color, trail_color = self.colors[name], tuple((c + 200) // 2 for c in self.colors[name])
        label = self.label(name)
        strips, strip_colors, strip_radii, n_strips = [], [], [], []
        origins, vectors, n_arrows = [], [], []
        seen: list[int] = []
        for k in range(len(x)):
            if not shown[k]:
                n_strips.append(0)
                n_arrows.append(0)
                continue
            seen.append(k)
            strips.append(boxes[k])
            strip_colors.append(color)
            strip_radii.append(0.15)
            trail = seen[-self.trail_steps:]
            if len(trail) >= 2:
                strips.append(centres[trail])
                strip_colors.append(trail_color)
                strip_radii.append(0.1)
            n_strips.append(len(strips) - sum(n_strips))
            reach = length / 2 + max(float(speed[k]), 0.0) * HEADING_LOOKAHEAD_S if np.isfinite(speed[k]) else length / 2
            origins.append(centres[k])
            vectors.append(reach * np.array([math.cos(h[k]), -math.sin(h[k])]))
            n_arrows.append(1)
        n_arrows_total = sum(n_arrows)
        columns = [*rr.LineStrips2D.columns(strips=strips, colors=strip_colors, radii=strip_radii,
                                            draw_order=[3.0] * len(strips)).partition(n_strips),
                   *rr.Arrows2D.columns(origins=np.reshape(origins, (-1, 2)), vectors=np.reshape(vectors, (-1, 2)),
                                        colors=[color] * n_arrows_total, radii=[0.12] * n_arrows_total,
                                        labels=[label] * n_arrows_total, show_labels=[True] * n_arrows_total,
                                        draw_order=[4.0] * n_arrows_total).partition(n_arrows)]
        rec.send_columns(f"world/vehicles/{_part(name)}", indexes=self.index(np.arange(len(x))), columns=columns)

    def speed(self, rec: rr.RecordingStream, name: str) -> None:
        v = np.asarray(self.log.vehicles[name]["speed"], dtype=float)
        rows = np.nonzero(self.on_map(name) & np.isfinite(v))[0]
        path = f"plots/speed/{_part(name)}"
        rec.log(path, rr.SeriesLines(names=[name], colors=[self.colors[name]],
                                     widths=[2.5 if self.roles[name] != "traffic" else 1.5]), static=True)
        if rows.size:
            rec.send_columns(path, indexes=self.index(rows), columns=rr.Scalars.columns(scalars=v[rows]))

    def belief(self, rec: rr.RecordingStream, agent: str, target: str, values: np.ndarray) -> None:
        values = np.asarray(values, dtype=float)
        steps = np.arange(1, len(values) + 1)
        keep = np.isfinite(values) & (steps <= self.log.steps)
        path = f"plots/belief/{_part(agent)}/{_part(target)}"
        color = self.colors.get(target, ROLE_COLORS["target"])
        rec.log(path, rr.SeriesLines(names=[f"{agent} about {target}"], colors=[color], widths=[2.5]), static=True)
        if keep.any():
            rec.send_columns(path, indexes=self.index(steps[keep]), columns=rr.Scalars.columns(scalars=values[keep]))

    def collision_list(self) -> list[tuple[int, float, str, str]]:
        out = []
        for t, a, b in self.log.collisions:
            k = self.step_of(t)
            if k is not None:
                out.append((k, float(t), str(a), str(b)))
        return sorted(out)

    def collisions(self, rec: rr.RecordingStream) -> None:
        hits = self.collision_list()
        if not hits:
            return
        vs = self.log.vehicles
        steps = sorted({k for k, *_ in hits})
        positions, labels, counts = [], [], []
        for k in steps:
            here = [(a, b) for kk, _, a, b in hits if kk == k]
            for a, b in here:
                positions.append(((vs[a]["x"][k] + vs[b]["x"][k]) / 2, (vs[a]["y"][k] + vs[b]["y"][k]) / 2))
                labels.append(f"{a} x {b}")
            counts.append(len(here))
        n = len(positions)
        columns = rr.Points2D.columns(positions=screen(np.array(positions, dtype=float)),
                                      colors=[COLLISION_COLOR] * n, radii=[1.2] * n, labels=labels,
                                      show_labels=[True] * n, draw_order=[5.0] * n).partition(counts)
        rec.send_columns("world/collisions", indexes=self.index(np.array(steps)), columns=columns)

    def event_list(self) -> list[tuple[int, str, str]]:
        log = self.log
        events = [(k, "ERROR", f"collision: {a} and {b} at t = {t:.2f} s") for k, t, a, b in self.collision_list()]
        for n in self.names:
            k = self.step_of((log.cleared_time_s or {}).get(n))
            if k is not None:
                events.append((k, "INFO", f"{n} clears the junction"))
        if log.truncated:
            events.append((log.steps, "WARN", f"time-out at t = {self.times[-1]:.2f} s"))
        events.sort(key=lambda e: e[0])
        return events

    def events(self, rec: rr.RecordingStream) -> None:
        events = self.event_list()
        if not events:
            return
        rows = np.array([k for k, _, _ in events])
        rec.send_columns("events", indexes=self.index(rows),
                         columns=rr.TextLog.columns(text=[e[2] for e in events], level=[e[1] for e in events]))

