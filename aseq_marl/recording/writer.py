"""The writer: every entity's columns built from an episode log and sent (:class:`_Writer`).

Vehicles, the map and the time series are here; the policy diagnostics, the
events and the blueprint are the mixins of :mod:`.diagnostics`, :mod:`.events`
and :mod:`.blueprint`."""

from __future__ import annotations

import functools
import warnings
import weakref
from contextlib import contextmanager
from typing import Any, Iterable, Iterator, Mapping

import numpy as np
import pyarrow as pa
import rerun as rr

from aseq_marl.episode import EpisodeLog
from aseq_marl.recording.blueprint import _BlueprintMixin
from aseq_marl.recording.columns import _rgba, _strips, _style, _Timelines, _trail_index
from aseq_marl.recording.constants import _SERIES_COLORS, COLORS, HEADING_LOOKAHEAD_S
from aseq_marl.recording.diagnostics import _DiagnosticsMixin
from aseq_marl.recording.events import _EventsMixin
from aseq_marl.recording.extract import _on_map
from aseq_marl.recording.geometry import conflict_zone, outlines, road_lines, screen
from envs.world import AGENTS


@functools.lru_cache(maxsize=512)
def _series_style(names: tuple, colors: tuple) -> list:
    """The static ``SeriesLines`` names and colours of a plot entity, built once per style
    (immutable Arrow data, shared by every file written in the process)."""
    return [rr.components.NameBatch(pa.array(list(names), pa.utf8())).described(rr.SeriesLines.descriptor_names()),
            rr.components.ColorBatch(_rgba(*colors)).described(rr.SeriesLines.descriptor_colors())]


_GEOMETRY_CACHE: dict[int, tuple] = {}
"""``id(world) -> (weakref to the world, its static map entities)``: every episode of an env
draws the same map, so its archetypes are built once (a weakref guards against id reuse)."""


def _geometry_archetypes(world) -> list[tuple[str, Any]]:
    """The static map entities of ``world`` (road, lane markings, box, paths, conflict zone and point)."""
    hit = _GEOMETRY_CACHE.get(id(world))
    if hit is not None and hit[0]() is world:
        return hit[1]

    def lines(strips, color, radius, order):
        return rr.LineStrips2D([screen(p) for p in strips], radii=radius, colors=_rgba(color), draw_order=order)

    edges, centre, box = road_lines(world)
    out = [("world/road", lines(edges, COLORS["road"], 0.08, 1.0)),
           ("world/lane_markings", lines(centre, COLORS["marking"], 0.05, 1.0)),
           ("world/box", lines([box], COLORS["box"], 0.05, 1.0))]
    for a in AGENTS:
        faint = [c // 2 + 60 for c in COLORS[a]]
        out.append((f"world/paths/{a}", lines([world.paths[a].points(400)], faint, 0.04, 2.0)))
    out.append(("world/conflict_zone", lines([conflict_zone(world)], COLORS["conflict"], 0.06, 3.0)))
    out.append(("world/conflict_point", rr.Points2D(screen(np.array([world.conflict_xy])), radii=0.3,
                                                    colors=_rgba(COLORS["conflict"]), labels=["conflict point"],
                                                    draw_order=3.0)))
    out = [(path, list(arch.as_component_batches())) for path, arch in out]
    try:
        ref = weakref.ref(world)
    except TypeError:  # not weak-referenceable: build every time
        return out
    if len(_GEOMETRY_CACHE) > 64:
        _GEOMETRY_CACHE.clear()
    _GEOMETRY_CACHE[id(world)] = (ref, out)
    return out


class _Writer(_DiagnosticsMixin, _EventsMixin, _BlueprintMixin):
    """Builds every entity's columns from an :class:`EpisodeLog` and sends them."""

    def __init__(self, rec: rr.RecordingStream, log: EpisodeLog, world, accelerations, *, trail_steps: int,
                 ttc_cap_s: float, events: Iterable[tuple[int, str, str]], bimatrix_table: bool):
        self.rec, self.log, self.world = rec, log, world
        self.bimatrix_table = bool(bimatrix_table)
        self.acc = {a: np.asarray(accelerations[a], dtype=float) for a in AGENTS}
        self.trail_steps = int(trail_steps)
        self.ttc_cap_s = float(ttc_cap_s)
        self.steps = np.arange(log.steps + 1)
        self.times = np.asarray(log.time_s, dtype=float)
        self.timelines = _Timelines(self.steps, self.times)
        self.entities: dict[str, int] = {}
        self.events: list[tuple[int, str, str]] = [(int(s), str(lv), str(t)) for s, lv, t in events]
        self.problems: list[str] = []
        self.recorded_extras: list[str] = []
        self.skipped_extras: list[str] = []
        self.shown = {a: _on_map(log, a) for a in AGENTS}

    # -- sending --------------------------------------------------------------

    def send(self, path: str, rows: np.ndarray, columns) -> None:
        rows = np.asarray(rows, dtype=np.int64)
        if rows.size == 0:
            return
        self.rec.send_columns(path, indexes=self.timelines.at(rows), columns=columns, strict=True)
        self.entities[path] = self.entities.get(path, 0) + int(rows.size)

    def static(self, path: str, archetype) -> None:
        self.rec.log(path, archetype, static=True, strict=True)
        self.entities.setdefault(path, 0)

    def scalars(self, path: str, rows: np.ndarray, values, name: str, color) -> None:
        """One time series: a row for each step with a finite value."""
        self.scalar_group(path, rows, {name: values}, {name: color})

    def scalar_group(self, path: str, rows: np.ndarray, series: Mapping[str, Any], colors: Mapping[str, Any]) -> None:
        """Several series in one entity, one Scalars instance each (one legend, one chunk).

        A row is logged where all are finite. If some are finite where others
        are not, each series gets an entity of its own (``path/<name>``) so
        nothing is lost.
        """
        names = list(series)
        rows = np.asarray(rows, dtype=np.int64)
        mat = np.column_stack([np.asarray(series[n], dtype=float).reshape(-1) for n in names])
        finite = np.isfinite(mat)
        keep = finite.all(axis=1)
        if len(names) > 1 and (finite.any(axis=1) & ~keep).any():
            for n in names:
                self.scalar_group(f"{path}/{n}", rows, {n: series[n]}, colors)
            return
        if not keep.any():
            return
        self.static(path, _series_style(tuple(names), tuple(tuple(colors[n]) for n in names)))
        self.send(path, rows[keep], rr.Scalars.columns(scalars=mat[keep]))

    @contextmanager
    def guarded(self, what: str) -> Iterator[None]:
        """Policy diagnostics may be malformed: a failure drops that entity, not the recording."""
        try:
            yield
        except Exception as exc:  # noqa: BLE001 - reported as an event and a warning
            msg = f"could not record {what}: {type(exc).__name__}: {exc}"
            self.problems.append(msg)
            warnings.warn(msg, RuntimeWarning, stacklevel=3)

    # -- content --------------------------------------------------------------

    def write(self) -> None:
        self.geometry()
        self.vehicles()
        self.series()
        for agent in AGENTS:
            self.diagnostics(agent)
        self.episode_events()
        self.text_events()
        self.meta()

    def geometry(self) -> None:
        for path, archetype in _geometry_archetypes(self.world):
            self.static(path, archetype)

    def vehicles(self) -> None:
        for a in AGENTS:
            v = self.log.vehicles[a]
            shown = self.shown[a]
            rows = np.nonzero(shown)[0]
            veh = self.world.vehicles[a]
            x, y, h, speed = v["x"][rows], v["y"][rows], v["heading"][rows], v["speed"][rows]
            lengths = shown.astype(np.int64)
            all_rows = self.steps
            box = screen(outlines(x, y, h, veh.length_m, veh.width_m))
            self.static(f"world/{a}/outline", _style(("outline", a, tuple(COLORS[a])), lambda: rr.LineStrips2D.from_fields(
                colors=_rgba(COLORS[a]), radii=[0.1], labels=[a], show_labels=True, draw_order=10.0)))
            self.send(f"world/{a}/outline", all_rows,
                      [rr.ComponentColumn(rr.LineStrips2D.descriptor_strips(),
                                          _strips(box.reshape(-1, 2), np.full(len(rows), 5)), lengths=lengths)])
            reach = veh.length_m / 2 + speed * HEADING_LOOKAHEAD_S
            vec = np.stack([np.cos(h) * reach, np.sin(h) * reach], axis=1)
            self.static(f"world/{a}/heading", _style(("heading", tuple(COLORS[a])), lambda: rr.Arrows2D.from_fields(
                colors=_rgba(COLORS[a]), radii=[0.08], draw_order=11.0)))
            self.send(f"world/{a}/heading", all_rows,
                      rr.Arrows2D.columns(origins=screen(np.stack([x, y], axis=1)),
                                          vectors=screen(vec)).partition(lengths))
            idx, tl = _trail_index(len(rows), self.trail_steps)
            pts = screen(np.stack([x, y], axis=1))[idx]
            self.static(f"world/{a}/trail", _style(("trail", tuple(COLORS[a])), lambda: rr.LineStrips2D.from_fields(
                colors=_rgba(COLORS[a]), radii=[0.05], draw_order=9.0)))
            self.send(f"world/{a}/trail", all_rows,
                      [rr.ComponentColumn(rr.LineStrips2D.descriptor_strips(), _strips(pts, tl), lengths=lengths)])
        k = self.collision_step()
        if k is not None:
            e, t = self.log.vehicles["ego"], self.log.vehicles["target"]
            mid = np.array([[(e["x"][k] + t["x"][k]) / 2, (e["y"][k] + t["y"][k]) / 2]])
            self.static("world/collision", rr.Points2D.from_fields(colors=_rgba(COLORS["collision"]), radii=[1.2],
                                                                    labels=["collision"], show_labels=True,
                                                                    draw_order=12.0))
            self.send("world/collision", np.array([k]), rr.Points2D.columns(positions=screen(mid)))

    def series(self) -> None:
        rows = self.steps
        for a in AGENTS:
            v, color = self.log.vehicles[a], COLORS[a]
            shown = self.shown[a]
            self.scalars(f"plots/speed/{a}", rows, np.where(shown, v["speed"], np.nan), a, color)
            self.scalars(f"plots/accel/{a}", rows, np.where(shown, v["accel"], np.nan), a, color)
            self.scalars(f"plots/ttc/{a}", rows, np.minimum(v["TTC"], self.ttc_cap_s), a, color)
            for group, parts in (("weights", ("W_s", "W_e", "W_c")), ("parts", ("f_s", "f_e", "f_c"))):
                self.scalar_group(f"plots/{group}/{a}", rows, {p: v[p] for p in parts}, _SERIES_COLORS)
            self.scalars(f"plots/payoff/{a}", rows, v["U"], a, color)
            self.scalars(f"plots/reward/{a}", rows, v["reward"], a, color)
        self.scalars("plots/distance", rows, self.log.distance(), "distance", COLORS["conflict"])
