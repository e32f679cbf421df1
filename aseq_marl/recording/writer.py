"""The writer: every entity of one episode's recording built from its log and sent
(:class:`EpisodeWriter`): vehicles, the map, the time series, the policy diagnostics, the
events and the viewer's blueprint."""

from __future__ import annotations

import functools
import hashlib
import math
import os
import re
import tempfile
import threading
import uuid
import warnings
import weakref
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.components import TensorDataBatch

from aseq_marl.episode import EpisodeLog
from aseq_marl.recording.columns import (
    ChunkBatches,
    Rows,
    StaticColumns,
    Timelines,
    any_values,
    as_scalar,
    list_column,
    numbers,
    offsets,
    on_map,
    present_rows,
    repeated,
    rgba,
    stacked,
    strips,
    style,
    tensor_array,
    text_column,
    trail_index,
    utf8,
    vec2_column,
    with_clears,
)
from aseq_marl.recording.scene import (
    BELIEF_LINE_WIDTHS,
    BELIEF_THRESHOLD,
    COLORS,
    HEADING_LOOKAHEAD_S,
    KNOWN_EXTRAS,
    LEVELS,
    SERIES_COLORS,
    SIM_TIME,
    STOP_SPEED_MPS,
    TABLE_MAX_CELLS,
    conflict_zone,
    faded,
    map_view_range,
    outlines,
    road_lines,
    screen,
)
from envs.world import AGENTS


def _color_code(color) -> int:
    """An RGB(A) colour as rerun's packed ``0xRRGGBBAA``."""
    return int(rgba(color)[0].as_py())


_FMT: dict[float, str] = {}


def _fmt(a: float) -> str:
    """``a`` signed with two decimals (``inf``, ``nan`` as such); memoised, as the values are
    mostly the few accelerations of the action grids."""
    hit = _FMT.get(a) if a != 0 else None  # 0.0 == -0.0, printed apart
    if hit is None:
        if len(_FMT) > 65536:
            _FMT.clear()
        hit = _FMT[a] = f"{a:+.2f}" if a - a == 0 else str(a)  # a - a is NaN for inf and NaN
    return hit


_PAIRS: dict[tuple[float, float], str] = {}


def _pair(a: float, b: float) -> str:
    """``(a, b)`` as ``"(+a.aa, +b.bb)"`` (:func:`_fmt`); memoised per pair of the action grids."""
    if (a == 0 and math.copysign(1.0, a) < 0) or (b == 0 and math.copysign(1.0, b) < 0):
        return f"({_fmt(a)}, {_fmt(b)})"  # -0.0 == 0.0 as a key, but printed apart
    key = (a, b)
    hit = _PAIRS.get(key)
    if hit is None:
        if len(_PAIRS) > 65536:
            _PAIRS.clear()
        hit = _PAIRS[key] = f"({_fmt(a)}, {_fmt(b)})"
    return hit


def _matrices(values: list):
    """Each value as a 2-D float array: one 3-D array where they share a shape, else a list."""
    arr = stacked(values)
    if arr is not None and arr.ndim in (2, 3) and len(arr) == len(values):
        return arr[:, None, :] if arr.ndim == 2 else arr
    return [np.atleast_2d(np.asarray(m, dtype=float)) for m in values]


def _points_of(col: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A per-step points diagnostic (one ``(a_ego, a_target)`` or ``(k, 2)`` per step, ``None``
    where absent) as ``(all points (P, 2), points per step, present per step)``: one conversion
    where every step has one point."""
    n = len(col)
    if n and all(v is not None for v in col):
        arr = stacked(col)
        if arr is not None and arr.shape == (n, 2):
            return arr, np.ones(n, dtype=np.int64), np.ones(n, dtype=bool)
    per_step = [None if v is None else np.asarray(v, dtype=float).reshape(-1, 2) for v in col]
    lens = np.array([0 if p is None else len(p) for p in per_step], dtype=np.int64)
    present = np.array([p is not None for p in per_step], dtype=bool)
    pts = [p for p in per_step if p is not None and len(p)]
    return (np.concatenate(pts) if pts else np.zeros((0, 2))), lens, present


class _TrailFrame:
    """Where each point goes in a vehicle's strips for ``n`` shown states and trails of up to
    ``k`` states (per state its outline's 5 points, then its trail): the same for every file
    of that length, so built once (:func:`_trail_frame`)."""

    def __init__(self, n: int, k: int):
        self.trail_index, tl = trail_index(n, k)
        per_state = 5 + tl
        starts = offsets(per_state)[:-1].astype(np.int64)
        self.points = int(per_state.sum())
        self.outline_at = (starts[:, None] + np.arange(5)[None, :]).reshape(-1)
        trail = np.ones(self.points, dtype=bool)
        trail[self.outline_at] = False
        self.trail_at = np.nonzero(trail)[0]
        self.strip_offsets = pa.array(offsets(np.column_stack([np.full(n, 5), tl]).reshape(-1)))


@functools.lru_cache(maxsize=256)
def _trail_frame(n: int, k: int) -> _TrailFrame:
    return _TrailFrame(n, k)


def _belief_table(col: list) -> np.ndarray:
    """Per step the belief of each ToM order as one ``(steps, orders)`` array, NaN where a step has
    no belief or fewer orders (one conversion where every step has all of them)."""
    if col and all(b is not None for b in col):
        arr = stacked(col)
        if arr is not None and arr.ndim == 2 and len(arr) == len(col):
            return arr
    rows = [None if b is None else np.asarray(b, dtype=float).reshape(-1) for b in col]
    k = max((len(b) for b in rows if b is not None), default=0)
    out = np.full((len(col), k), np.nan)
    for i, b in enumerate(rows):
        if b is not None:
            out[i, :len(b)] = b
    return out


def _padded(col: list | None, n: int) -> list:
    """A per-step diagnostic cut or padded with ``None`` to ``n`` steps (all ``None`` if absent)."""
    if col is None:
        return [None] * n
    col = list(col[:n])
    return col + [None] * (n - len(col))


def _pair_texts(col: list) -> list[str | None]:
    """``"(a, b)"`` of each step's first two values (signed, two decimals), ``None`` where absent;
    converted in one array where every step has one of the same shape."""
    if col and all(v is not None for v in col):
        arr = stacked(col)
        arr = arr.reshape(len(col), -1) if arr is not None and arr.size else None
        if arr is not None and arr.shape[1] >= 2:
            return [_pair(a, b) for a, b in arr[:, :2].tolist()]
    out: list[str | None] = []
    for v in col:
        if v is None:
            out.append(None)
            continue
        a, b = np.asarray(v, dtype=float).reshape(-1)[:2].tolist()
        out.append(_pair(a, b))
    return out


@functools.lru_cache(maxsize=512)
def _series_style(names: tuple, colors: tuple, widths: tuple | None = None) -> StaticColumns:
    """The static ``SeriesLines`` names, colours (and line widths, px) of a plot entity, built
    once per style (immutable Arrow data, shared by every file written in the process)."""
    out = [rr.components.NameBatch(pa.array(list(names), pa.utf8())).described(rr.SeriesLines.descriptor_names()),
           rr.components.ColorBatch(rgba(*colors)).described(rr.SeriesLines.descriptor_colors())]
    if widths is not None:
        out.append(rr.components.StrokeWidthBatch(list(widths)).described(rr.SeriesLines.descriptor_widths()))
    return StaticColumns(out, shared=True)


_SCALARS = rr.Scalars.descriptor_scalars()
_POSITIONS = rr.Points2D.descriptor_positions()
_POINT_COLORS, _POINT_RADII = rr.Points2D.descriptor_colors(), rr.Points2D.descriptor_radii()
_POINT_LABELS = rr.Points2D.descriptor_labels()
_STRIPS, _BAR_VALUES, _TENSOR = (rr.LineStrips2D.descriptor_strips(), rr.BarChart.descriptor_values(),
                                 rr.Tensor.descriptor_data())
_ORIGINS, _VECTORS = rr.Arrows2D.descriptor_origins(), rr.Arrows2D.descriptor_vectors()
_LOG_TEXT, _LOG_LEVEL = rr.TextLog.descriptor_text(), rr.TextLog.descriptor_level()
PROPERTIES_PATH = "__properties"
"""where rerun keeps a recording's properties (``rerun_bindings.new_property_entity_path([])``)"""
_INFO_NAME = rr.ComponentDescriptor("RecordingInfo:name", archetype="rerun.archetypes.RecordingInfo",
                                    component_type="rerun.components.Name")
_INFO_START = rr.ComponentDescriptor("RecordingInfo:start_time", archetype="rerun.archetypes.RecordingInfo",
                                     component_type="rerun.components.Timestamp")
_DOC_TEXT, _DOC_MEDIA = rr.TextDocument.descriptor_text(), rr.TextDocument.descriptor_media_type()

_GEOMETRY_CACHE: dict[int, tuple] = {}
"""``id(world) -> (weakref to the world, its static map entities)``: every episode of an env
draws the same map, so its archetypes are built once (a weakref guards against id reuse)."""


def _geometry_archetypes(world) -> list[tuple[str, Any]]:
    """The static map of ``world``: one entity ``world/map`` holding the road edges, lane
    markings, box, both paths and the conflict zone as one batch of line strips (a colour and
    radius per strip, drawn in that order) and the conflict point (one chunk for the whole map:
    rerun's cost is per chunk)."""
    hit = _GEOMETRY_CACHE.get(id(world))
    if hit is not None and hit[0]() is world:
        return hit[1]

    edges, centre, box = road_lines(world)
    groups = [(edges, COLORS["road"], 0.08), (centre, COLORS["marking"], 0.05), ([box], COLORS["box"], 0.05)]
    for a in AGENTS:
        groups.append(([world.paths[a].points(400)], [c // 2 + 60 for c in COLORS[a]], 0.04))
    groups.append(([conflict_zone(world)], COLORS["conflict"], 0.06))
    strips_, colors, radii = [], [], []
    for polylines, color, radius in groups:
        for line in polylines:
            strips_.append(screen(line))
            colors.append(color)
            radii.append(radius)
    lines = rr.LineStrips2D(strips_, radii=radii, colors=rgba(*colors), draw_order=1.0)
    point = rr.Points2D(screen(np.array([world.conflict_xy])), radii=0.3, colors=rgba(COLORS["conflict"]),
                        labels=["conflict point"], draw_order=3.0)
    out = [("world/map", StaticColumns(list(lines.as_component_batches()) + list(point.as_component_batches()),
                                       shared=True))]
    try:
        ref = weakref.ref(world)
    except TypeError:  # not weak-referenceable: build every time
        return out
    if len(_GEOMETRY_CACHE) > 64:
        _GEOMETRY_CACHE.clear()
    _GEOMETRY_CACHE[id(world)] = (ref, out)
    return out


def build_blueprint(layout: tuple) -> rrb.Blueprint:
    """The blueprint of :meth:`EpisodeWriter.layout`: the map over the event log; speed,
    acceleration, TTC and P(malicious) over tabs of the other plots; the Q-values over tabs
    of the game and the episode facts."""
    ttc_cap_s, x_range, y_range, span, belief, aseq, game_distance, extras, q_agents, games = layout

    def plot(name: str, origin: str, y_range=None) -> rrb.TimeSeriesView:
        axis = rrb.ScalarAxis(range=y_range) if y_range is not None else None
        return rrb.TimeSeriesView(name=name, origin=origin, axis_y=axis)

    map_view = rrb.Spatial2DView(name="map", origin="world", visual_bounds=rrb.VisualBounds2D(
        x_range=list(x_range), y_range=list(y_range)))
    left = rrb.Vertical(map_view, rrb.TextLogView(name="events", origin="events"), row_shares=[3, 1])
    main = [plot("speed (m/s)", "plots/speed"), plot("acceleration (m/s^2)", "plots/accel"),
            plot(f"TTC (s, capped at {ttc_cap_s:g})", "plots/ttc", [0.0, ttc_cap_s])]
    if belief:
        # a margin around [0, 1]: a belief pinned at its floor or ceiling is not drawn on the frame's edge
        main.append(plot("P(malicious) and beliefs (ego)", "plots/belief/ego", [-0.05, 1.05]))
    # plots/reward and plots/parts are in the recording but not in a view (add one in the viewer)
    more = [plot("payoff weights W_s, W_e, W_c (target paler)", "plots/weights"), plot("payoff U", "plots/payoff"),
            plot("distance (m)", "plots/distance")]
    if aseq:
        more.insert(0, plot("R_ToM, R_Game, R (ego)", "plots/aseq/ego"))
    if game_distance:
        more.append(plot("distance to the nearest equilibrium (m/s^2)", "plots/game_distance"))
    if extras:
        more.append(plot("other diagnostics", "plots/extras"))
    middle = rrb.Vertical(*main, rrb.Tabs(*more), row_shares=[1] * len(main) + [1.3])
    right: list = [rrb.BarChartView(name=f"Q-values ({a}) over a (m/s^2)", origin=f"q_values/{a}") for a in q_agents]
    tabs = []
    for a, present in games:
        base = f"game/{a}"
        tabs.append(rrb.Spatial2DView(
            name=f"equilibria ({a}): x = a_ego, up = a_target", origin=base,
            contents=[f"{base}/actions", f"{base}/points"],
            visual_bounds=rrb.VisualBounds2D(x_range=[-span, span], y_range=[-span, span])))
        for name in ("payoff_ego", "payoff_target"):
            if name in present:
                tabs.append(rrb.TensorView(name=f"{name} ({a})", origin=f"{base}/{name}"))
        if "summary" in present:
            tabs.append(rrb.TextDocumentView(name=f"game ({a})", origin=f"{base}/summary"))
    if tabs:
        right.append(rrb.Tabs(*tabs))
    right.append(rrb.TextDocumentView(name="episode", origin="meta"))
    layout_ = rrb.Horizontal(left, middle, rrb.Vertical(*right), column_shares=[2.2, 2.0, 1.6])
    return rrb.Blueprint(layout_, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="expanded", timeline=SIM_TIME))


_BLUEPRINT_CHUNKS: dict[tuple, list] = {}
"""``layout -> the blueprint's chunks``: building a blueprint logs ~50 archetypes through rerun's
Python layer (~5 ms); its chunks are the same for every file of one layout."""


def blueprint_chunks(layout: tuple) -> list:
    """The chunks of :func:`build_blueprint` ``(layout)``, built once per layout and process:
    the blueprint is saved with rerun's ``Blueprint.save`` to a temporary ``.rbl`` and read
    back with ``rerun.chunk.RrdReader``."""
    hit = _BLUEPRINT_CHUNKS.get(layout)
    if hit is None:
        with tempfile.TemporaryDirectory(prefix="aseq_blueprint_") as tmp:
            path = Path(tmp) / "layout.rbl"
            build_blueprint(layout).save("aseq_marl", path)
            reader = rr.chunk.RrdReader(path)
            hit = list(reader.stream(store=reader.blueprints()[0]))
        if len(_BLUEPRINT_CHUNKS) > 64:
            _BLUEPRINT_CHUNKS.clear()
        _BLUEPRINT_CHUNKS[layout] = hit
    return hit


_BLUEPRINT_STREAMS: dict[tuple, tuple] = {}
"""``(process id, application id, layout) -> (blueprint stream, its memory sink's storage)``"""
_BLUEPRINT_LOCK = threading.Lock()


def send_blueprint(rec: rr.RecordingStream, application_id: str, layout: tuple) -> None:
    """Send the blueprint of ``layout`` to ``rec``, active and default, as
    ``rec.send_blueprint(build_blueprint(layout))`` would, at a fraction of the cost.

    One blueprint stream per application id and layout (rerun's ``new_blueprint`` and a
    memory sink, as ``send_blueprint`` makes for every call) is kept for the process; each
    file re-sends the layout's cached chunks (:func:`blueprint_chunks`) into it and hands
    what the memory sink holds to ``rec``. Files of one layout thus carry the same blueprint
    (same content and blueprint id). Should rerun's bindings differ from 0.41's, it falls
    back to ``rec.send_blueprint``.
    """
    key = (os.getpid(), application_id, layout)  # a forked child makes a stream of its own
    with _BLUEPRINT_LOCK:
        try:
            bindings = rr.bindings
            chunks = blueprint_chunks(layout)
            hit = _BLUEPRINT_STREAMS.get(key)
            if hit is None:
                stream = rr.RecordingStream._from_native(bindings.new_blueprint(
                    application_id=application_id, make_default=False, make_thread_default=False,
                    default_enabled=True))
                hit = (stream, stream.memory_recording().storage)
                if len(_BLUEPRINT_STREAMS) > 64:
                    _BLUEPRINT_STREAMS.clear()
                _BLUEPRINT_STREAMS[key] = hit
            stream, storage = hit
            rr.send_chunks(chunks, recording=stream)
            send = bindings.send_blueprint
        except (AttributeError, TypeError, IndexError, OSError, RuntimeError):  # rerun API drift, no temp folder
            rec.send_blueprint(build_blueprint(layout), make_active=True, make_default=True)
            return
        send(storage, True, True, recording=rec.to_native())


BLUEPRINT_REVISION = 1
"""Bumped whenever :func:`build_blueprint` draws a layout differently: part of a shared
blueprint's file name, so a folder never pairs a file with an older drawing of its layout."""

BLUEPRINT_MODES = ("embedded", "shared", "none")
"""Where a recording's blueprint goes (:func:`aseq_marl.recording.record_episode`)."""


@functools.lru_cache(maxsize=256)
def shared_blueprint_name(application_id: str, layout: tuple) -> str:
    """The file name of the shared blueprint of ``layout``: ``<application id>-<digest>.rbl``,
    content-addressed (the digest of the layout, the application id and
    :data:`BLUEPRINT_REVISION`), so files of one layout in one folder share one ``.rbl``."""
    digest = hashlib.sha256(repr((BLUEPRINT_REVISION, application_id, layout)).encode()).hexdigest()[:12]
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", application_id)[:40] or "recording"
    return f"{stem}-{digest}.rbl"


def write_shared_blueprint(directory: str | os.PathLike, application_id: str, layout: tuple) -> Path:
    """The shared blueprint of ``layout`` in ``directory`` (:func:`shared_blueprint_name`),
    written with rerun's ``Blueprint.save`` under a temporary name and moved into place
    unless the folder already has it (its name is its content)."""
    path = Path(directory) / shared_blueprint_name(application_id, layout)
    if path.is_file():
        return path
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        build_blueprint(layout).save(application_id, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


class EpisodeWriter:
    """Builds every entity's columns from an :class:`EpisodeLog` and sends them."""

    def __init__(self, rec: rr.RecordingStream, log: EpisodeLog, world, accelerations, *, trail_steps: int,
                 ttc_cap_s: float, events: Iterable[tuple[int, str, str]], bimatrix_table: bool,
                 blueprint: str = "embedded", application_id: str = "aseq_marl"):
        self.rec, self.log, self.world = rec, log, world
        if blueprint not in BLUEPRINT_MODES:
            raise ValueError(f"blueprint must be one of {', '.join(BLUEPRINT_MODES)}, got {blueprint!r}")
        self.blueprint_mode, self.application_id = blueprint, application_id
        self.bimatrix_table = bool(bimatrix_table)
        self.acc = {a: np.asarray(accelerations[a], dtype=float) for a in AGENTS}
        self.trail_steps = int(trail_steps)
        self.ttc_cap_s = float(ttc_cap_s)
        self.steps = np.arange(log.steps + 1)
        self.times = np.asarray(log.time_s, dtype=float)
        self.timelines = Timelines(self.steps, self.times)
        self.batches = ChunkBatches(self.timelines)
        self._styles: dict[str, StaticColumns] = {}
        self._clears: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        self.entities: dict[str, int] = {}
        self.events: list[tuple[int, str, str]] = [(int(s), str(lv), str(t)) for s, lv, t in events]
        self.problems: list[str] = []
        self.decisions: list[tuple[int, str, str]] = []
        self.recorded_extras: list[str] = []
        self.skipped_extras: list[str] = []
        self.shown = {a: on_map(log, a) for a in AGENTS}
        self._layout: tuple | None = None
        self._points: dict[tuple[str, str], tuple] = {}

    # -- sending --------------------------------------------------------------

    def send(self, path: str, rows: np.ndarray, columns) -> None:
        """Add an entity's columns (one row per entry of ``rows``); sent by :meth:`flush`."""
        rows = np.asarray(rows, dtype=np.int64)
        st = self._styles.pop(path, None)
        if rows.size == 0:
            return
        if st is not None:
            columns = list(columns) + [repeated(d, arr, len(rows), (st.serial, j) if st.shared else None)
                                       for j, (d, arr) in enumerate(st.columns)]
        self.batches.add(path, rows, columns)
        self.entities[path] = self.entities.get(path, 0) + int(rows.size)

    def styled(self, path: str, archetype) -> None:
        """The style (colours, radii, labels, draw order) of a temporal spatial entity: sent in
        every row of its next :meth:`send` instead of a static chunk of its own (one chunk per
        entity instead of two; a 2D view reads each component at the time cursor either way)."""
        self._styles[path] = archetype if isinstance(archetype, StaticColumns) else StaticColumns(archetype)

    def static(self, path: str, archetype) -> None:
        """Add an entity's static components (an archetype or its component batches)."""
        self.batches.add_static(path, archetype)
        self.entities.setdefault(path, 0)

    def flush(self) -> None:
        """Send everything added, one chunk per entity (:class:`ChunkBatches`)."""
        self.batches.send(self.rec)
        self.batches = ChunkBatches(self.timelines)

    def scalars(self, path: str, rows: np.ndarray, values, name: str, color) -> None:
        """One time series: a row for each step with a finite value."""
        self.scalar_group(path, rows, {name: values}, {name: color})

    def scalar_group(self, path: str, rows: np.ndarray, series: Mapping[str, Any], colors: Mapping[str, Any],
                     widths: Mapping[str, float] | None = None) -> None:
        """Several series in one entity, one Scalars instance each (one legend, one chunk).

        A row holds the series that are finite there. The series are ordered by
        how many rows they have (most first, ties in the given order) and a row
        with fewer values leaves out the *last* ones: rerun draws a missing
        trailing instance as a break of that series (and never a NaN). That
        covers a vehicle that has left the map (its series ends while the
        other's goes on). If the missing values of a row are not the last ones
        in that order, or the first row is not complete (the viewer counts the
        series on it), each series gets an entity of its own (``path/<name>``)
        so nothing is lost. Rows with no finite value are left out.
        """
        rows = np.asarray(rows, dtype=np.int64)
        mat = np.column_stack([np.asarray(series[n], dtype=float).reshape(-1) for n in series])
        self._send_scalars(path, rows, series, colors, widths, mat, np.isfinite(mat))

    def _send_scalars(self, path: str, rows: np.ndarray, series: Mapping[str, Any], colors: Mapping[str, Any],
                      widths: Mapping[str, float] | None, mat: np.ndarray, finite: np.ndarray) -> None:
        """:meth:`scalar_group` of the matrix ``mat`` (a column per series) and its finiteness."""
        names = list(series)
        full = finite.all(axis=1)
        if (full | ~finite.any(axis=1)).all():  # every row has all the series or none (the common case)
            if full.any():
                self.styled(path, self._series_style(names, colors, widths))
                self.send(path, rows[full], [list_column(_SCALARS, pa.array(mat[full].reshape(-1)),
                                                         per_row=len(names))])
            return
        order = np.argsort(-finite.sum(axis=0), kind="stable")
        mat, finite, names = mat[:, order], finite[:, order], [names[i] for i in order]
        counts = finite.sum(axis=1)
        keep = counts > 0
        prefix = (finite == (np.arange(len(names))[None, :] < counts[:, None])).all()
        if len(names) > 1 and not (prefix and counts[keep][0] == len(names)):
            for n in names:
                self.scalar_group(f"{path}/{n}", rows, {n: series[n]}, colors, widths)
            return
        # the names and colours in every row of the entity's one chunk (the viewer reads the names
        # of the first row and a colour per point): no static chunk of its own
        self.styled(path, self._series_style(names, colors, widths))
        self.send(path, rows[keep], [list_column(_SCALARS, pa.array(mat[finite]), counts[keep])])

    @staticmethod
    def _series_style(names: list[str], colors: Mapping[str, Any], widths: Mapping[str, float] | None):
        return _series_style(tuple(names), tuple(tuple(colors[n]) for n in names),
                             None if widths is None else tuple(float(widths[n]) for n in names))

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
        self.flush()

    def geometry(self) -> None:
        for path, archetype in _geometry_archetypes(self.world):
            self.static(path, archetype)

    def vehicles(self) -> None:
        """``world/<a>``: per state, the outline and the trail as two line strips and the
        heading as an arrow (labelled with the agent), all in one chunk; empty rows once
        the vehicle has left the map."""
        for a in AGENTS:
            v = self.log.vehicles[a]
            shown = self.shown[a]
            rows = np.nonzero(shown)[0]
            veh = self.world.vehicles[a]
            x, y, h, speed = v["x"][rows], v["y"][rows], v["heading"][rows], v["speed"][rows]
            lengths = pa.array(offsets(shown.astype(np.int64)))  # the offsets of the origins and vectors
            box = screen(outlines(x, y, h, veh.length_m, veh.width_m))  # (n, 5, 2)
            centres = screen(np.stack([x, y], axis=1))
            frame = _trail_frame(len(rows), self.trail_steps)
            # per shown state: its outline's 5 points, then its trail's points
            pts = np.empty((frame.points, 2))
            pts[frame.outline_at] = box.reshape(-1, 2)
            pts[frame.trail_at] = centres[frame.trail_index]
            reach = veh.length_m / 2 + speed * HEADING_LOOKAHEAD_S
            vec = np.stack([np.cos(h) * reach, np.sin(h) * reach], axis=1)
            color = tuple(COLORS[a])
            self.styled(f"world/{a}", style(("vehicle", a, color), lambda: (
                list(rr.LineStrips2D.from_fields(colors=rgba(color, color), radii=[0.1, 0.05],
                                                 draw_order=10.0).as_component_batches())
                + list(rr.Arrows2D.from_fields(colors=rgba(color), radii=[0.08], labels=[a], show_labels=True,
                                               draw_order=11.0).as_component_batches()))))
            self.send(f"world/{a}", self.steps,
                      [list_column(_STRIPS, strips(pts, strip_offsets=frame.strip_offsets),
                                   pa.array(offsets(2 * shown.astype(np.int64)))),
                       vec2_column(_ORIGINS, centres, lengths), vec2_column(_VECTORS, screen(vec), lengths)])
        k = self.collision_step()
        if k is not None:
            e, t = self.log.vehicles["ego"], self.log.vehicles["target"]
            mid = np.array([[(e["x"][k] + t["x"][k]) / 2, (e["y"][k] + t["y"][k]) / 2]])
            self.styled("world/collision", rr.Points2D.from_fields(colors=rgba(COLORS["collision"]), radii=[1.2],
                                                                    labels=["collision"], show_labels=True,
                                                                    draw_order=12.0))
            self.send("world/collision", np.array([k]), [vec2_column(_POSITIONS, screen(mid))])

    def series(self) -> None:
        """The per-vehicle time series: one entity per quantity with one series per vehicle
        (speed, acceleration, TTC, payoff U, reward), and the payoff weights and parts per vehicle."""
        rows, log = self.steps, self.log
        veh = {a: log.vehicles[a] for a in AGENTS}
        per_vehicle = {
            "speed": {a: np.where(self.shown[a], veh[a]["speed"], np.nan) for a in AGENTS},
            "accel": {a: np.where(self.shown[a], veh[a]["accel"], np.nan) for a in AGENTS},
            "ttc": {a: np.minimum(veh[a]["TTC"], self.ttc_cap_s) for a in AGENTS},
            "payoff": {a: veh[a]["U"] for a in AGENTS},
            "reward": {a: veh[a]["reward"] for a in AGENTS},
        }
        groups = [(f"plots/{quantity}", series, COLORS) for quantity, series in per_vehicle.items()]
        for group, parts in (("weights", ("W_s", "W_e", "W_c")), ("parts", ("f_s", "f_e", "f_c"))):
            series = {f"{p} ({a})": veh[a][p] for a in AGENTS for p in parts}
            colors = {f"{p} ({a})": SERIES_COLORS[p] if a == "ego" else faded(SERIES_COLORS[p])
                      for a in AGENTS for p in parts}
            groups.append((f"plots/{group}", series, colors))
        groups.append(("plots/distance", {"distance": log.distance()}, {"distance": COLORS["conflict"]}))
        self.scalar_groups(rows, groups)

    def scalar_groups(self, rows: np.ndarray, groups: list[tuple[str, Mapping[str, Any], Mapping[str, Any]]]) -> None:
        """Several :meth:`scalar_group` entities on the same rows: one matrix and one finiteness
        check for all, then each group's columns (:meth:`_send_scalars`)."""
        columns = [np.asarray(v, dtype=float).reshape(-1) for _, series, _ in groups for v in series.values()]
        if not columns or any(len(c) != len(rows) for c in columns):
            for path, series, colors in groups:
                self.scalar_group(path, rows, series, colors)
            return
        rows = np.asarray(rows, dtype=np.int64)
        mat = np.column_stack(columns)
        finite = np.isfinite(mat)
        j = 0
        for path, series, colors in groups:
            k = len(series)
            self._send_scalars(path, rows, series, colors, None, mat[:, j:j + k], finite[:, j:j + k])
            j += k

    def layout(self) -> tuple:
        """Everything the blueprint depends on (which views have data, the TTC cap, the map's
        and the game view's bounds), hashable: files with the same layout share one blueprint
        (:func:`send_blueprint` builds its chunks once). Memoised per set of entities."""
        key = tuple(k for k in self.entities if k not in ("meta", PROPERTIES_PATH))  # what views show
        if self._layout is not None and self._layout[0] == key:
            return self._layout[1]
        self._layout = (key, self._compute_layout())
        return self._layout[1]

    def _compute_layout(self) -> tuple:
        have = set(self.entities)

        def under(prefix: str) -> bool:
            return any(p == prefix or p.startswith(prefix + "/") for p in have)

        span = float(max(np.abs(self.acc["ego"]).max(), np.abs(self.acc["target"]).max())) + 1.0
        x_range, y_range = map_view_range(self.world)
        games = tuple((a, tuple(n for n in ("payoff_ego", "payoff_target", "summary") if f"game/{a}/{n}" in have))
                      for a in AGENTS if under(f"game/{a}"))
        return (self.ttc_cap_s, tuple(x_range), tuple(y_range), span,
                under("plots/belief/ego"), under("plots/aseq/ego"), under("plots/game_distance"), under("plots/extras"),
                tuple(a for a in AGENTS if under(f"q_values/{a}")), games)

    def blueprint_file(self) -> str:
        """What ``meta``'s ``blueprint`` says: ``embedded``, ``none``, or the shared blueprint's
        file name (:func:`shared_blueprint_name`) beside the recording."""
        if self.blueprint_mode == "shared":
            return shared_blueprint_name(self.application_id, self.layout())
        return self.blueprint_mode

    def blueprint(self) -> rrb.Blueprint:
        """The viewer's layout for this file (see the package docstring)."""
        return build_blueprint(self.layout())

    def with_clears(self, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`columns.with_clears` up to the last step, memoised per set of steps (the game's
        entities share theirs)."""
        key = np.asarray(steps, dtype=np.int64).tobytes()
        hit = self._clears.get(key)
        if hit is None:
            hit = self._clears[key] = with_clears(steps, self.log.steps)
        return hit

    def step_of(self, t: float | None) -> int | None:
        if t is None:
            return None
        return int(np.argmin(np.abs(self.times - t)))

    def collision_step(self) -> int | None:
        return self.step_of(self.log.collision_time_s) if self.log.collided else None

    def episode_events(self) -> None:
        log, world = self.log, self.world
        other = {"ego": "target", "target": "ego"}
        passed = {}
        for a in AGENTS:
            v = log.vehicles[a]
            before = v["s"] < world.s_conflict[a]
            cross = np.nonzero(before[:-1] & ~before[1:])[0]
            if cross.size:
                passed[a] = int(cross[0]) + 1
                self.events.append((passed[a], "INFO", f"{a} passes the conflict point"))
            moving = v["speed"] >= STOP_SPEED_MPS
            stops = np.nonzero(moving[:-1] & ~moving[1:] & self.shown[a][1:])[0] + 1
            for k in stops:
                d = world.s_conflict[a] - v["s"][k]
                where = f"{d:.1f} m before the conflict point" if d > 0 else f"{-d:.1f} m past the conflict point"
                self.events.append((int(k), "INFO", f"{a} stops, {where}"))
            k = self.step_of(log.cleared_time_s.get(a))
            if k is not None:
                self.events.append((k, "INFO", f"{a} clears the intersection"))
        if not log.collided and passed:
            first = min(passed, key=lambda a: passed[a])
            second = other[first]
            if passed.get(second, math.inf) > passed[first]:
                self.events.append((passed[first], "INFO", f"{second} yields: {first} passes the conflict point first"))
        k = self.collision_step()
        if k is not None:
            self.events.append((k, "ERROR", f"collision at t = {self.times[k]:.2f} s"))
        if log.truncated:
            self.events.append((log.steps, "WARN", f"time-out at t = {self.times[-1]:.2f} s"))

    def text_events(self) -> None:
        last = self.log.steps
        events = [(min(max(s, 0), last), lv, t) for s, lv, t in self.events]
        events += [(last, "ERROR", p) for p in self.problems]
        events += self.decisions
        events.sort(key=lambda e: e[0])  # stable: same-step events keep their order, decisions last
        if not events:
            return
        levels = [lv if lv in LEVELS else "INFO" for _, lv, _ in events]
        self.send("events", np.array([e[0] for e in events]),
                  [text_column(_LOG_TEXT, [e[2] for e in events]), text_column(_LOG_LEVEL, levels)])

    def properties(self, name: str, start_time_ns: int) -> None:
        """The recording's name and start time (rerun's ``RecordingInfo`` at ``/__properties``,
        what ``send_recording_name`` and the stream's own properties would send)."""
        self.static(PROPERTIES_PATH, StaticColumns.of([(_INFO_NAME, utf8([name])),
                                                       (_INFO_START, pa.array([int(start_time_ns)], pa.int64()))]))

    def meta(self) -> None:
        log = self.log
        info = {"scenario": log.scenario, "dt_s": float(log.dt_s), "steps": int(log.steps),
                "duration_s": float(self.times[-1]), "collided": bool(log.collided),
                "collision_time_s": float("nan") if log.collision_time_s is None else float(log.collision_time_s),
                "truncated": bool(log.truncated)}
        for a in AGENTS:
            t = log.cleared_time_s.get(a)
            info[f"{a}_cleared_time_s"] = float("nan") if t is None else float(t)
        info["blueprint"] = self.blueprint_file()
        doc = [f"# {log.scenario}", "",
               f"- steps: {log.steps} (dt = {log.dt_s} s, {self.times[-1]:.2f} s)",
               f"- collision: {'at t = %.2f s' % log.collision_time_s if log.collided else 'none'}",
               f"- truncated (time-out): {log.truncated}"]
        doc += [f"- {a} cleared: {log.cleared_time_s.get(a)}" for a in AGENTS]
        doc.append(f"- diagnostics recorded: {', '.join(sorted(self.recorded_extras)) or 'none'}")
        if self.skipped_extras:
            doc.append(f"- diagnostics skipped (not scalar): {', '.join(sorted(self.skipped_extras))}")
        if self.problems:
            doc.append("- problems: " + "; ".join(self.problems))
        if self.blueprint_mode == "shared":
            doc.append(f"- layout: the shared blueprint `{info['blueprint']}` beside this file "
                       f"(`rerun THIS.rrd {info['blueprint']}`, or `aseq replay THIS.rrd`)")
        self.static("meta", any_values(info))
        self.static("meta", StaticColumns.of([(_DOC_TEXT, utf8(["\n".join(doc)])), (_DOC_MEDIA, utf8(["text/markdown"]))]))

    def diagnostics(self, agent: str) -> None:
        prefix = f"{agent}/"
        extras = {k[len(prefix):]: col for k, col in self.log.extras.items() if k.startswith(prefix)}
        if not extras:
            return
        if "q_values" in extras:
            with self.guarded(f"{agent}/q_values"):
                self.q_values(agent, present_rows(extras["q_values"]))
        if "p_malicious" in extras or "beliefs" in extras:
            with self.guarded(f"{agent}/p_malicious, beliefs"):
                self.beliefs(agent, extras)
        if any(k in extras for k in ("R_ToM", "R_Game", "R", "game_distance")):
            with self.guarded(f"{agent}/R_ToM, R_Game, R, game_distance"):
                self.aseq_rewards(agent, extras)
        if any(k in extras for k in ("payoff_ego", "payoff_target", "equilibria", "nearest", "played")):
            with self.guarded(f"{agent}/game"):
                self.game(agent, extras)
        if "decision" in extras:
            with self.guarded(f"{agent}/decision"):  # in the event log, level DEBUG
                r = present_rows(extras["decision"])
                self.decisions += [(int(k), "DEBUG", f"{agent}: {d}") for k, d in zip(r.steps, r.values)]
        for name, col in extras.items():
            key = f"{agent}/{name}"
            if name in KNOWN_EXTRAS:
                self.recorded_extras.append(key)
                continue
            r = present_rows(col)
            vals = [as_scalar(x) for x in r.values]
            if not r.values or any(x is None for x in vals):
                self.skipped_extras.append(key)
                continue
            with self.guarded(key):
                self.scalars(f"plots/extras/{agent}/{name}", r.steps, vals, name, COLORS[agent])
                self.recorded_extras.append(key)

    def q_values(self, agent: str, r: Rows) -> None:
        if not r.values:
            return
        rows = stacked(r.values)
        if rows is not None and rows.size:
            rows = rows.reshape(len(r.values), -1)  # one vector per step
        else:  # ragged
            rows = [np.asarray(q, dtype=float).reshape(-1) for q in r.values]
        abscissa = self.acc[agent]
        if (rows.shape[1] == len(abscissa)) if isinstance(rows, np.ndarray) else \
                all(len(q) == len(abscissa) for q in rows):
            widths = np.full(len(abscissa), 0.8 * (np.min(np.diff(abscissa)) if len(abscissa) > 1 else 1.0))
            self.styled(f"q_values/{agent}", style(("q_values", tuple(abscissa), tuple(COLORS[agent])), lambda: [
                TensorDataBatch(abscissa).described(rr.BarChart.descriptor_abscissa()),
                rr.components.LengthBatch(widths).described(rr.BarChart.descriptor_widths()),
                rr.components.ColorBatch(rgba(COLORS[agent])).described(rr.BarChart.descriptor_color())]))
        self.send(f"q_values/{agent}", r.steps,
                  [list_column(_BAR_VALUES, tensor_array(rows))])

    def beliefs(self, agent: str, extras: Mapping[str, list]) -> None:
        """The belief panel: one entity ``plots/belief/<agent>`` with a list of series,
        P(malicious) (the belief eq18 reads) first, then the belief of each ToM order
        (when there are several); more lines plug in as more series. An order whose
        belief equals P(malicious) at every step is not drawn twice (it would hide the
        P(malicious) line under its own): P(malicious) is named after it. Also the 0.5
        crossings of P(malicious) as events."""
        n = self.log.steps
        series: dict[str, np.ndarray] = {}
        if "p_malicious" in extras:
            series["P(malicious)"] = numbers(extras["p_malicious"])
        if "beliefs" in extras:
            table = _belief_table(extras["beliefs"])  # (steps, orders), NaN where an order is missing
            k = table.shape[1]
            if k >= 2:  # a single order is P(malicious) itself
                for j in range(k):
                    vals = table[:, j]
                    p = series.get("P(malicious)")
                    if p is not None and np.array_equal(p, vals, equal_nan=True):
                        series[f"P(malicious) = order {j + 1}"] = series.pop("P(malicious)")
                        continue
                    series[f"order {j + 1}"] = vals
        if not series:
            return
        length = max(len(v) for v in series.values())
        series = {name: np.concatenate([v, np.full(length - len(v), np.nan)]) for name, v in series.items()}
        colors, widths = {}, {}
        orders = [name for name in series if name.startswith("order ")]
        for name in series:
            if name.startswith("P(malicious)"):
                colors[name], widths[name] = SERIES_COLORS["p_malicious"], BELIEF_LINE_WIDTHS[0]
            else:
                f = orders.index(name) / max(len(orders) - 1, 1)
                colors[name], widths[name] = (int(90 + 150 * f), 120, int(255 - 150 * f)), BELIEF_LINE_WIDTHS[1]
        self.scalar_group(f"plots/belief/{agent}", np.arange(1, length + 1), series, colors, widths)
        p = next((v for name, v in series.items() if name.startswith("P(malicious)")), None)
        if p is None:
            return
        p = np.asarray(p[:n], dtype=float)
        at = np.nonzero(np.isfinite(p))[0]  # steps - 1 with a belief
        above = p[at] > BELIEF_THRESHOLD
        for c in (np.nonzero(above[1:] != above[:-1])[0] + 1).tolist():  # a crossing from the last finite value
            now, x = bool(above[c]), float(p[at[c]])
            word = "rises above" if now else "falls below"
            self.events.append((int(at[c]) + 1, "WARN" if now else "INFO",
                                f"{agent}: P(malicious) {word} {BELIEF_THRESHOLD} ({x:.3f})"))

    def aseq_rewards(self, agent: str, extras: Mapping[str, list]) -> None:
        """R_ToM, R_Game and R (eq19) in one plot; the game distance in its own."""
        names = [k for k in ("R_ToM", "R_Game", "R") if k in extras]
        if names:
            series = {k: numbers(extras[k]) for k in names}
            self.scalar_group(f"plots/aseq/{agent}", np.arange(1, len(series[names[0]]) + 1), series, SERIES_COLORS)
        if "game_distance" in extras:
            vals = numbers(extras["game_distance"])
            self.scalars(f"plots/game_distance/{agent}", np.arange(1, len(vals) + 1), vals, "distance", COLORS[agent])

    def game(self, agent: str, extras: Mapping[str, list]) -> None:
        """The bimatrix (two tensors) and the equilibria in acceleration space.

        Where a step has no game (e.g. the target has left) after one that
        had, a row with no instances clears the view instead of leaving the
        last game on screen.
        """
        base = f"game/{agent}"
        acc_e, acc_t = self.acc["ego"], self.acc["target"]
        grid = np.stack(np.meshgrid(acc_e, acc_t, indexing="ij"), axis=-1).reshape(-1, 2)
        self.static(f"{base}/actions", style(("actions", tuple(acc_e), tuple(acc_t)), lambda: rr.Points2D(
            screen(grid), radii=0.06, colors=rgba(COLORS["grid"]))))
        for name in ("payoff_ego", "payoff_target"):
            if name in extras:
                r = present_rows(extras[name])
                if r.values:
                    rows, lengths = self.with_clears(r.steps)
                    self.send(f"{base}/{name}", rows,
                              [list_column(_TENSOR, tensor_array(_matrices(r.values), ("ego action", "target action")),
                                           lengths)])
        self.game_points(agent, extras)
        self.summary_documents(agent, extras)

    GAME_POINTS = (("nearest", "nearest", 0.32), ("equilibria", "equilibrium", 0.22), ("played", "played", 0.16))
    """``(diagnostic, label and colour, radius)`` of the points in ``game/<a>/points``, in drawing
    order (the nearest equilibrium's larger disc under the equilibrium it marks)"""

    def game_points(self, agent: str, extras: Mapping[str, list]) -> None:
        """``game/<a>/points``: per step, the equilibria (any number), the nearest one and the
        joint action played, as one batch of points with a colour, radius and label each
        (one chunk); an empty row after the last step with a game."""
        n = self.log.steps
        kinds = [k for k in self.GAME_POINTS if k[0] in extras]
        parts = [self.points(agent, name, extras) for name, _, _ in kinds]  # (xy, points per step, present)
        present = np.zeros(n, dtype=bool)
        for _, _, has in parts:
            present |= has
        steps = np.nonzero(present)[0] + 1
        if steps.size == 0:
            return
        rows, shown = self.with_clears(steps)
        # every point, ordered by step, then by kind (the drawing order of GAME_POINTS)
        step_of = np.concatenate([np.repeat(np.arange(n), lens) for _, lens, _ in parts])
        kind_of = np.concatenate([np.full(int(lens.sum()), j) for j, (_, lens, _) in enumerate(parts)])
        order = np.lexsort((kind_of, step_of))
        xy, kind = np.concatenate([p[0] for p in parts])[order], kind_of[order]
        lengths = np.zeros(len(rows), dtype=np.int64)
        lengths[shown.astype(bool)] = sum(lens for _, lens, _ in parts)[rows[shown.astype(bool)] - 1]
        lengths = pa.array(offsets(lengths))  # shared by the four columns
        codes = np.array([_color_code(COLORS[k]) for _, k, _ in kinds], dtype=np.uint32)
        radii = np.array([r for _, _, r in kinds], dtype=np.float32)
        names = pa.array([k for _, k, _ in kinds], pa.utf8())
        self.send(f"game/{agent}/points", rows,
                  [vec2_column(_POSITIONS, screen(xy), lengths),
                   list_column(_POINT_COLORS, pa.array(codes[kind]), lengths),
                   list_column(_POINT_RADII, pa.array(radii[kind]), lengths),
                   list_column(_POINT_LABELS, names.take(pa.array(kind)), lengths)])

    def summary_documents(self, agent: str, extras: Mapping[str, list]) -> None:
        """``game/<agent>/summary``: per step, a markdown text of the decision, the nearest and
        played joint actions, the distance to the nearest equilibrium and the equilibria."""
        n = self.log.steps
        keys = ("decision", "equilibria", "nearest", "played", "game_distance", "payoff_ego", "payoff_target")
        cols = {k: _padded(extras.get(k), n) for k in keys}
        pairs = {k: _pair_texts(cols[k]) for k in ("nearest", "played")}
        distances = [None if d is None else f"{float(d):.3f}" for d in cols["game_distance"]]
        present = np.zeros(n, dtype=bool)
        for k in keys:
            if k in extras:
                present |= np.array([v is not None for v in cols[k]], dtype=bool)
        acc_e, acc_t = self.acc["ego"], self.acc["target"]
        times = self.times.tolist()
        steps = (np.nonzero(present)[0] + 1).tolist()
        # each part of the text, per step (None: left out), then one join per step
        parts = [[f"**step {k}**, t = {times[k]:.2f} s" for k in steps],
                 [None if (d := cols["decision"][k - 1]) is None else f"- decision: {d}" for k in steps]]
        for key in ("nearest", "played"):
            parts.append([None if (p := pairs[key][k - 1]) is None else f"- {key} (a_ego, a_target): {p} m/s^2"
                          for k in steps])
        parts.append([None if (d := distances[k - 1]) is None else
                      f"- distance to the nearest equilibrium: {d} m/s^2" for k in steps])
        parts.append(self._equilibria_lines(agent, extras, steps))
        if self.bimatrix_table:
            parts.append([self._bimatrix_lines(cols, k - 1, acc_e, acc_t) for k in steps])
        docs = ["\n".join([p for p in doc if p is not None]) for doc in zip(*parts)]
        self.send(f"game/{agent}/summary", np.asarray(steps),
                  [text_column(_DOC_TEXT, docs), text_column(_DOC_MEDIA, ["text/markdown"] * len(docs))])

    def points(self, agent: str, name: str, extras: Mapping[str, list]) -> tuple:
        """:func:`_points_of` the diagnostic ``name`` of ``agent``, memoised (the game's points
        and its summary both read the equilibria)."""
        key = (agent, name)
        if key not in self._points:
            self._points[key] = _points_of(_padded(extras[name], self.log.steps))
        return self._points[key]

    def _equilibria_lines(self, agent: str, extras: Mapping[str, list], steps: list[int]) -> list[str | None]:
        """``- equilibria (k): (a, b), ...`` of each of ``steps`` (1-based), ``None`` where absent."""
        if "equilibria" not in extras:
            return [None] * len(steps)
        xy, lens, present = self.points(agent, "equilibria", extras)
        texts = [_pair(a, b) for a, b in xy.tolist()]
        ends, lens, present = np.cumsum(lens).tolist(), lens.tolist(), present.tolist()
        return [f"- equilibria ({lens[k - 1]}): " + ", ".join(texts[ends[k - 1] - lens[k - 1]:ends[k - 1]])
                if present[k - 1] else None for k in steps]

    def _bimatrix_lines(self, cols: Mapping[str, list], i: int, acc_e, acc_t) -> str | None:
        """The bimatrix table of step ``i + 1`` after a blank line, or ``None`` without both payoffs."""
        pe, pt = cols["payoff_ego"][i], cols["payoff_target"][i]
        if pe is None or pt is None:
            return None
        return "\n".join([""] + self._bimatrix_table(np.atleast_2d(np.asarray(pe, float)),
                                                      np.atleast_2d(np.asarray(pt, float)), acc_e, acc_t,
                                                      cols["played"][i]))

    @staticmethod
    def _bimatrix_table(pe, pt, acc_e, acc_t, played) -> list[str]:
        if pe.shape != pt.shape or pe.size > TABLE_MAX_CELLS:
            return [f"(bimatrix {pe.shape} / {pt.shape}: see the tensor views)"]
        rows_acc = acc_e if len(acc_e) == pe.shape[0] else np.arange(pe.shape[0], dtype=float)
        cols_acc = acc_t if len(acc_t) == pe.shape[1] else np.arange(pe.shape[1], dtype=float)
        bold = None
        if played is not None:
            p = np.asarray(played, dtype=float).reshape(-1)
            bold = (int(np.argmin(np.abs(rows_acc - p[0]))), int(np.argmin(np.abs(cols_acc - p[1]))))
        out = ["payoffs u_ego / u_target; rows: a_ego, columns: a_target (m/s^2); **played**", "",
               "| a_ego \\ a_target | " + " | ".join(f"{c:+g}" for c in cols_acc) + " |",
               "|---" * (len(cols_acc) + 1) + "|"]
        for r, a in enumerate(rows_acc):
            cells = []
            for c in range(len(cols_acc)):
                cell = f"{pe[r, c]:.3g} / {pt[r, c]:.3g}"
                cells.append(f"**{cell}**" if bold == (r, c) else cell)
            out.append(f"| {a:+g} | " + " | ".join(cells) + " |")
        return out

