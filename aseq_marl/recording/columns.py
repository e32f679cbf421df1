"""Columns: an :class:`aseq_marl.episode.EpisodeLog` turned into the Arrow columns rerun sends
(timelines, colours, strips, points, texts, tensors; rows where a value is present), and
:class:`ChunkBatches`, which gathers a file's columns and sends them as a few record batches."""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass
from typing import Iterable

import numpy as np
import pyarrow as pa
from rerun.components import LineStrip2DBatch, TensorDataBatch
from rerun.encodings import Vec2DBatch

from aseq_marl.episode import EpisodeLog
from aseq_marl.recording.scene import SIM_TIME, STEP


class IndexColumn:
    """A ready Arrow index column (rerun's ``TimeColumnLike`` protocol)."""

    def __init__(self, name: str, array: pa.Array):
        self.name, self.array = name, array

    def timeline_name(self) -> str:
        return self.name

    def as_arrow_array(self) -> pa.Array:
        return self.array


class Timelines:
    """Both timelines of one episode, built once; :meth:`at` selects rows."""

    def __init__(self, steps: np.ndarray, times_s: np.ndarray):
        self.steps = pa.array(np.asarray(steps, dtype=np.int64), pa.int64())
        # exact nanoseconds: float seconds * 1e9 truncated would turn 0.3 s into 299999999 ns
        ns = np.round(np.asarray(times_s, dtype=float) * 1e9).astype(np.int64)
        self.times = pa.array(ns, pa.int64()).cast(pa.duration("ns"))

    def at(self, rows: np.ndarray) -> list[IndexColumn]:
        rows = np.asarray(rows, dtype=np.int64)
        n = len(rows)
        if n and rows[-1] - rows[0] == n - 1 and (n < 3 or (np.diff(rows) == 1).all()):
            # a contiguous range (most entities: every step, or steps 1..n): zero-copy slices
            return [IndexColumn(STEP, self.steps.slice(int(rows[0]), n)),
                    IndexColumn(SIM_TIME, self.times.slice(int(rows[0]), n))]
        idx = pa.array(rows)
        return [IndexColumn(STEP, self.steps.take(idx)), IndexColumn(SIM_TIME, self.times.take(idx))]


def rgba(*colors) -> pa.Array:
    """Colours as rerun's packed ``0xRRGGBBAA`` (bypasses rerun's slow per-call colour conversion).
    Memoised: Arrow arrays are immutable, and the same few colours recur in every file."""
    return rgba_cached(tuple(tuple(int(v) for v in c) for c in colors))


@functools.lru_cache(maxsize=256)
def rgba_cached(colors: tuple) -> pa.Array:
    packed = [(int(c[0]) << 24) | (int(c[1]) << 16) | (int(c[2]) << 8) | (int(c[3]) if len(c) > 3 else 255)
              for c in colors]
    return pa.array(packed, pa.uint32())


def tensor_array(rows: Iterable[np.ndarray], dim_names: tuple[str, ...] | None = None) -> pa.Array:
    """One rerun ``TensorData`` per row, as a single Arrow array (float64 buffers).

    ``rr.components.TensorDataBatch`` converts only one tensor ("Tensors do
    not support batches"), and a 2-D array given to ``BarChart.columns`` is
    read as *one* 2-D tensor (a warning, and the data is dropped). This
    builds the ``struct<shape, names, buffer>`` column of the
    ``TensorDataBatch`` Arrow type row by row, so ``k`` rows give ``k``
    tensors of their own shapes (ragged lengths are fine).
    """
    dtype = TensorDataBatch._ARROW_DATATYPE
    rows = [np.asarray(r, dtype=np.float64) for r in rows]
    n = len(rows)
    same = n > 0 and all(r.shape == rows[0].shape for r in rows)
    if same:  # the usual case (one game size per episode): whole-array operations
        ndims = np.full(n, rows[0].ndim, dtype=np.int64)
        shape_values = np.tile(np.asarray(rows[0].shape, dtype=np.uint64), n)
        sizes = np.full(n, rows[0].size, dtype=np.int64)
        flat = np.stack(rows).reshape(-1)
    else:
        ndims = np.array([r.ndim for r in rows], dtype=np.int64)
        shape_values = np.concatenate([np.asarray(r.shape, dtype=np.uint64) for r in rows]) if n else \
            np.zeros(0, np.uint64)
        sizes = np.array([r.size for r in rows], dtype=np.int64)
        flat = np.concatenate([r.ravel() for r in rows]) if n else np.zeros(0)
    shape = pa.ListArray.from_arrays(pa.array(offsets(ndims)), pa.array(shape_values, pa.uint64()),
                                     type=dtype.field("shape").type)
    names_type = dtype.field("names").type
    if dim_names is None:
        names = pa.nulls(n, type=names_type)
    elif same:
        names = pa.array([list(dim_names) if rows[0].ndim == len(dim_names) else None] * n, type=names_type)
    else:
        per_row = [list(dim_names) if r.ndim == len(dim_names) else None for r in rows]
        names = pa.array(per_row, type=names_type)
    union = dtype.field("buffer").type
    f64 = [f.name for f in union].index("F64")
    children = [pa.nulls(0, type=f.type) for f in union]
    children[f64] = pa.ListArray.from_arrays(pa.array(offsets(sizes)), pa.array(flat, pa.float64()),
                                             type=union[f64].type)
    type_ids = pa.array(np.full(n, union.type_codes[f64], dtype=np.int8))
    value_offsets = pa.array(np.arange(n, dtype=np.int32))
    # the same construction rerun uses for a single tensor (rerun._unions.build_dense_union)
    buffer = pa.Array.from_buffers(type=union, length=n, buffers=[None, type_ids.buffers()[1],
                                                                  value_offsets.buffers()[1]], children=children)
    return pa.StructArray.from_arrays([shape, names, buffer], fields=list(dtype))


def utf8(texts: list[str]) -> pa.Array:
    """Strings as Arrow utf8 (rerun takes it as is; its own conversion is per element)."""
    return pa.array([str(t) for t in texts], pa.utf8())


def offsets(lengths: np.ndarray) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)


def strips(points: np.ndarray, lengths: np.ndarray) -> LineStrip2DBatch:
    """A batch of line strips: ``lengths[i]`` consecutive rows of ``points (M, 2)`` each."""
    inner = Vec2DBatch(np.asarray(points, dtype=np.float32).reshape(-1, 2)).as_arrow_array()
    arr = pa.ListArray.from_arrays(pa.array(offsets(lengths)), inner, type=LineStrip2DBatch._ARROW_DATATYPE)
    return LineStrip2DBatch(arr)


def trail_index(n: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of the trails ``[max(0, i-k+1), i]`` for ``i < n``, flat, and their lengths."""
    i = np.arange(n)
    start = np.maximum(i - k + 1, 0)
    lengths = i - start + 1
    offs = offsets(lengths)[:-1]
    idx = np.arange(int(lengths.sum())) - np.repeat(offs, lengths) + np.repeat(start, lengths)
    return idx, lengths


_SERIALS = itertools.count()


class StaticColumns:
    """Static components ready to send: ``(descriptor, one-row Arrow list)`` per component,
    converted once from an archetype or component batches (rerun's per-call conversion
    costs more than sending them)."""

    def __init__(self, batches, *, shared: bool = False):
        if hasattr(batches, "as_component_batches"):
            batches = batches.as_component_batches()
        self.columns = []
        for b in batches:
            flat = b.as_arrow_array()
            self.columns.append((b.component_descriptor(), pa.ListArray.from_arrays(
                pa.array(np.array([0, len(flat)], dtype=np.int32)), flat)))
        self.shared = shared
        """the same object in every file (a cached style or map): its chunk is cached too"""
        self.serial = next(_SERIALS)
        """unique in the process (unlike ``id``, never reused): a key of cached chunks"""

    @classmethod
    def of(cls, columns: list[tuple[object, pa.Array]]) -> StaticColumns:
        """From ``(descriptor, flat Arrow array)`` pairs built by the caller."""
        out = cls(())
        out.columns = [(d, pa.ListArray.from_arrays(pa.array(np.array([0, len(a)], dtype=np.int32)), a))
                       for d, a in columns]
        return out


_REPEATED: dict[tuple, pa.Array] = {}


def repeated(descriptor, one_row: pa.ListArray, n: int, key: tuple | None = None) -> Column:
    """The one-row list ``one_row`` (a static component) repeated in ``n`` rows; memoised
    under ``key`` (with ``n``) when given (Arrow arrays are immutable)."""
    if key is not None:
        hit = _REPEATED.get((key, n))
        if hit is None:
            if len(_REPEATED) > 4096:
                _REPEATED.clear()
            hit = _REPEATED[(key, n)] = repeated(descriptor, one_row, n).array
        return Column(descriptor, hit)
    flat = one_row.values
    k = len(flat)
    return Column(descriptor, pa.ListArray.from_arrays(pa.array(np.arange(0, n * k + 1, max(k, 1), dtype=np.int32)
                                                                if k else np.zeros(n + 1, dtype=np.int32)),
                                                       flat.take(pa.array(np.tile(np.arange(k), n)))))


def any_values(values: dict) -> StaticColumns:
    """``rr.AnyValues(**values)`` (bool, int, float, str values) without rerun's per-value parsing."""
    cols = []
    for k, v in values.items():
        kind = pa.bool_() if isinstance(v, bool) else pa.int64() if isinstance(v, int) else \
            pa.float64() if isinstance(v, float) else pa.utf8()
        cols.append((_descriptor(k), pa.array([v if kind != pa.utf8() else str(v)], kind)))
    return StaticColumns.of(cols)


@functools.lru_cache(maxsize=256)
def _descriptor(name: str):
    import rerun as rr
    return rr.ComponentDescriptor(name)


_STYLES: dict[tuple, StaticColumns] = {}


def style(key: tuple, build) -> StaticColumns:
    """A static archetype that is the same in every file (a vehicle's outline style, the
    action grid, ...), converted once per process (``key`` names it; ``build()`` makes it)."""
    hit = _STYLES.get(key)
    if hit is None:
        if len(_STYLES) > 1024:
            _STYLES.clear()
        hit = _STYLES[key] = StaticColumns(build(), shared=True)
    return hit


@dataclass
class Rows:
    """Per-step diagnostics of one key: the steps that have a value, and the values."""

    steps: np.ndarray
    values: list


def on_map(log: EpisodeLog, agent: str) -> np.ndarray:
    """The states in which ``agent`` is drawn: while alive, and the state in
    which it left the map (``EpisodeLog.on_map`` where the log has it)."""
    if hasattr(log, "on_map"):
        return np.asarray(log.on_map(agent), dtype=bool)
    alive = log.vehicles[agent]["alive"].astype(bool)
    return alive | np.concatenate([[True], alive[:-1]])


def present_rows(col: list) -> Rows:
    idx = [i for i, v in enumerate(col) if v is not None]
    return Rows(np.asarray(idx, dtype=np.int64) + 1, [col[i] for i in idx])


def with_clears(steps: np.ndarray, last: int) -> tuple[np.ndarray, np.ndarray]:
    """``steps`` plus each step right after a run of them (up to ``last``), and
    1 / 0 per row: present / a clearing row."""
    steps = np.asarray(steps, dtype=np.int64)
    after = np.setdiff1d(steps + 1, steps)
    after = after[after <= last]
    rows = np.union1d(steps, after)
    return rows, np.isin(rows, steps).astype(np.int64)


def as_scalar(v) -> float | None:
    if isinstance(v, (bool, int, float, np.number, np.bool_)):
        return float(v)
    if isinstance(v, np.ndarray) and v.size == 1 and np.issubdtype(v.dtype, np.number):
        return float(v.reshape(()))
    return None


def numbers(col: list) -> np.ndarray:
    """A per-step scalar diagnostic as floats (NaN where missing); anything else is an error."""
    if all(isinstance(v, (float, int)) and not isinstance(v, bool) for v in col):
        return np.array(col, dtype=float)  # plain numbers: no per-value checks
    out = np.full(len(col), np.nan)
    for i, v in enumerate(col):
        if v is None:
            continue
        x = as_scalar(v)
        if x is None:
            raise TypeError(f"expected a number at step {i + 1}, got {type(v).__name__}")
        out[i] = x
    return out


class Column:
    """A ready component column (rerun's ``ComponentColumn`` protocol: ``component_descriptor()``
    and ``as_arrow_array()``, one list entry per row) built without rerun's per-call conversion."""

    def __init__(self, descriptor, array: pa.Array):
        self.descriptor, self.array = descriptor, array

    def component_descriptor(self):
        return self.descriptor

    def as_arrow_array(self) -> pa.Array:
        return self.array


def list_column(descriptor, values: pa.Array, lengths: np.ndarray) -> Column:
    """``values`` (flat Arrow array) cut into rows of ``lengths`` instances."""
    return Column(descriptor, pa.ListArray.from_arrays(pa.array(offsets(np.asarray(lengths))), values))


def _field(name: str, array: pa.Array, meta: dict[bytes, bytes]) -> tuple[pa.Field, pa.Array]:
    return pa.field(name, array.type, metadata=meta), array


def _component_meta(path: str, descriptor) -> dict[bytes, bytes]:
    meta = {b"rerun:kind": b"data", b"rerun:entity_path": path.encode(),
            b"rerun:component": descriptor.component.encode()}
    if descriptor.archetype:
        meta[b"rerun:archetype"] = descriptor.archetype.encode()
    if descriptor.component_type:
        meta[b"rerun:component_type"] = descriptor.component_type.encode()
    return meta


_SHARED_CHUNKS: dict[tuple, list] = {}
"""``(entity, serials) per entity -> chunks`` of shared static columns (see :meth:`ChunkBatches.shared_chunks`)"""


class ChunkBatches:
    """Every entity's columns of one file, sent as a few Arrow record batches.

    Calling ``send_columns`` / ``log`` once per entity costs ~0.3 ms of CPU each
    (rerun's Python conversion and one native call); here the columns are
    gathered, entities with the same rows share one record batch (one column
    per entity and component), all static data shares one, and
    ``rerun.chunk.Chunk.from_record_batch`` cuts them into the same chunks
    (one per entity and kind) that ``send_columns`` would make, sent with one
    ``rr.send_chunks``.
    """

    def __init__(self, timelines: Timelines):
        self.timelines = timelines
        self.static_columns: dict[tuple[str, str], tuple[str, object, pa.Array]] = {}
        self.shared_static: dict[str, list[StaticColumns]] = {}
        self.groups: dict[bytes, tuple[np.ndarray, dict[tuple[str, str], tuple[str, object, pa.Array]]]] = {}

    def add_static(self, path: str, batches) -> None:
        """``batches``: :class:`StaticColumns`, an archetype or component batches."""
        if not isinstance(batches, StaticColumns):
            batches = StaticColumns(batches)
        if batches.shared:
            self.shared_static.setdefault(path, []).append(batches)
            return
        for d, arr in batches.columns:
            self.static_columns[(path, d.component)] = (path, d, arr)

    def add(self, path: str, rows: np.ndarray, columns) -> None:
        rows = np.asarray(rows, dtype=np.int64)
        _, cols = self.groups.setdefault(rows.tobytes(), (rows, {}))
        for c in columns:
            d = c.component_descriptor()
            arr = c.as_arrow_array()
            if len(arr) != len(rows):
                raise ValueError(f"{path}: {d.component} has {len(arr)} rows for {len(rows)} steps")
            cols[(path, d.component)] = (path, d, arr)

    def record_batches(self) -> list[tuple[pa.RecordBatch, bool]]:
        """``(record batch, temporal)`` of everything added."""
        out = []
        if self.static_columns:
            fields = [_field(f"{p}:{d.component}", a, _component_meta(p, d)) for p, d, a in self.static_columns.values()]
            out.append((pa.RecordBatch.from_arrays([a for _, a in fields], schema=pa.schema([f for f, _ in fields])),
                        False))
        for rows, cols in self.groups.values():
            fields = [_field(ix.name, ix.array, {b"rerun:kind": b"index", b"rerun:index_name": ix.name.encode()})
                      for ix in self.timelines.at(rows)]
            fields += [_field(f"{p}:{d.component}", a, _component_meta(p, d)) for p, d, a in cols.values()]
            out.append((pa.RecordBatch.from_arrays([a for _, a in fields], schema=pa.schema([f for f, _ in fields])),
                        True))
        return out

    def shared_chunks(self) -> list:
        """The chunks of the shared static columns (:attr:`StaticColumns.shared`: the map, the
        styles), cut once per combination and process and re-sent to every file that has it."""
        import rerun as rr

        if not self.shared_static:
            return []
        key = tuple((p, tuple(c.serial for c in cols)) for p, cols in sorted(self.shared_static.items()))
        hit = _SHARED_CHUNKS.get(key)
        if hit is None:
            cols = {(p, d.component): (p, d, arr) for p, objs in sorted(self.shared_static.items())
                    for o in objs for d, arr in o.columns}
            fields = [_field(f"{p}:{d.component}", a, _component_meta(p, d)) for p, d, a in cols.values()]
            rb = pa.RecordBatch.from_arrays([a for _, a in fields], schema=pa.schema([f for f, _ in fields]))
            hit = rr.chunk.Chunk.from_record_batch(rb, index=None)
            if len(_SHARED_CHUNKS) > 256:
                _SHARED_CHUNKS.clear()
            _SHARED_CHUNKS[key] = hit
        return hit

    def send(self, rec) -> None:
        import rerun as rr

        chunks = list(self.shared_chunks())
        for rb, temporal in self.record_batches():
            if temporal:
                chunks += rr.chunk.Chunk.from_record_batch(rb)
            else:
                chunks += rr.chunk.Chunk.from_record_batch(rb, index=None)
        rr.send_chunks(chunks, recording=rec)


_VEC2 = pa.list_(pa.field("item", pa.float32(), nullable=False), 2)


def vec2_column(descriptor, xy: np.ndarray, lengths: np.ndarray | None = None) -> Column:
    """2-D points ``(M, 2)`` (positions, origins, vectors) as a component column: ``lengths[i]``
    points in row ``i`` (one point per row without ``lengths``)."""
    flat = pa.array(np.ascontiguousarray(np.asarray(xy, dtype=np.float32).reshape(-1)))
    points = pa.FixedSizeListArray.from_arrays(flat, type=_VEC2)
    if lengths is None:
        lengths = np.ones(len(points), dtype=np.int64)
    return list_column(descriptor, points, lengths)


def text_column(descriptor, texts: list[str]) -> Column:
    """One string per row (a TextLog's text or level, a TextDocument's text)."""
    return list_column(descriptor, utf8(texts), np.ones(len(texts), dtype=np.int64))
