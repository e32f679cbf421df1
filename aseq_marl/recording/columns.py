"""Columns: an :class:`aseq_marl.episode.EpisodeLog` turned into the Arrow columns rerun sends
(timelines, colours, strips, points, texts, tensors; rows where a value is present), and
:class:`ChunkBatches`, which gathers a file's columns and sends them as one chunk per entity."""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass
from typing import Iterable

import numpy as np
import pyarrow as pa
from rerun.components import LineStrip2DBatch, TensorDataBatch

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
        self._steps = np.asarray(steps, dtype=np.int64)
        # exact nanoseconds: float seconds * 1e9 truncated would turn 0.3 s into 299999999 ns
        self._ns = np.round(np.asarray(times_s, dtype=float) * 1e9).astype(np.int64)
        self.steps = pa.array(self._steps, pa.int64())
        self.times = pa.array(self._ns, pa.duration("ns"))
        self._at: dict[bytes, list[IndexColumn]] = {}

    def at(self, rows: np.ndarray) -> list[IndexColumn]:
        """Both index columns at ``rows`` (memoised per set of rows: most entities share theirs)."""
        rows = np.asarray(rows, dtype=np.int64)
        key = rows.tobytes()
        hit = self._at.get(key)
        if hit is None:
            hit = self._at[key] = self._select(rows)
        return hit

    def _select(self, rows: np.ndarray) -> list[IndexColumn]:
        n = len(rows)
        if n and rows[-1] - rows[0] == n - 1 and (n < 3 or (np.diff(rows) == 1).all()):
            # a contiguous range (most entities: every step, or steps 1..n): zero-copy slices
            return [IndexColumn(STEP, self.steps.slice(int(rows[0]), n)),
                    IndexColumn(SIM_TIME, self.times.slice(int(rows[0]), n))]
        return [IndexColumn(STEP, pa.array(self._steps[rows], pa.int64())),
                IndexColumn(SIM_TIME, pa.array(self._ns[rows], pa.duration("ns")))]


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
    """One rerun ``TensorData`` per row, as a single Arrow array (float64 buffers). ``rows`` may
    be an array of two or more dimensions: one tensor of ``rows.shape[1:]`` per entry.

    ``rr.components.TensorDataBatch`` converts only one tensor ("Tensors do
    not support batches"), and a 2-D array given to ``BarChart.columns`` is
    read as *one* 2-D tensor (a warning, and the data is dropped). This
    builds the ``struct<shape, names, buffer>`` column of the
    ``TensorDataBatch`` Arrow type row by row, so ``k`` rows give ``k``
    tensors of their own shapes (ragged lengths are fine).
    """
    if isinstance(rows, np.ndarray) and rows.ndim >= 2:  # already stacked: one tensor of rows.shape[1:] per row
        stacked = np.asarray(rows, dtype=np.float64)
    else:
        rows = [np.asarray(r, dtype=np.float64) for r in rows]
        stacked = np.stack(rows) if rows and all(r.shape == rows[0].shape for r in rows) else None
    if stacked is not None and len(stacked):  # the usual case (one game size per episode)
        shape, names, value_offsets, type_ids, positions, children = _uniform_tensor_parts(
            len(stacked), stacked.shape[1:], dim_names)
        flat = stacked.reshape(-1)
    else:
        n = len(rows)
        ndims = np.array([r.ndim for r in rows], dtype=np.int64)
        shape_values = np.concatenate([np.asarray(r.shape, dtype=np.uint64) for r in rows]) if n else \
            np.zeros(0, np.uint64)
        shape = pa.ListArray.from_arrays(pa.array(offsets(ndims)), pa.array(shape_values, pa.uint64()),
                                         type=_TENSOR_TYPE.field("shape").type)
        names_type = _TENSOR_TYPE.field("names").type
        if dim_names is None:
            names = pa.nulls(n, type=names_type)
        else:
            names = pa.array([list(dim_names) if r.ndim == len(dim_names) else None for r in rows], type=names_type)
        value_offsets = pa.array(offsets(np.array([r.size for r in rows], dtype=np.int64)))
        type_ids, positions, children = _union_parts(n)
        flat = np.concatenate([r.ravel() for r in rows]) if n else np.zeros(0)
    union = _TENSOR_TYPE.field("buffer").type
    children = list(children)
    children[_F64] = pa.ListArray.from_arrays(value_offsets, pa.array(flat, pa.float64()), type=union[_F64].type)
    # the same construction rerun uses for a single tensor (rerun._unions.build_dense_union)
    buffer = pa.Array.from_buffers(type=union, length=len(shape), buffers=[None, type_ids, positions],
                                   children=children)
    return pa.StructArray.from_arrays([shape, names, buffer], fields=list(_TENSOR_TYPE))


_TENSOR_TYPE = TensorDataBatch._ARROW_DATATYPE
_F64 = [f.name for f in _TENSOR_TYPE.field("buffer").type].index("F64")


def _union_parts(n: int) -> tuple:
    """The dense union's type ids and positions (buffers) of ``n`` F64 tensors, and its empty children."""
    union = _TENSOR_TYPE.field("buffer").type
    type_ids = pa.array(np.full(n, union.type_codes[_F64], dtype=np.int8)).buffers()[1]
    positions = pa.array(np.arange(n, dtype=np.int32)).buffers()[1]
    return type_ids, positions, tuple(pa.nulls(0, type=f.type) for f in union)


@functools.lru_cache(maxsize=256)
def _uniform_tensor_parts(n: int, shape: tuple, dim_names: tuple | None) -> tuple:
    """Everything but the values of ``n`` tensors of one ``shape``: the shape and names
    columns, the values' offsets, the union's buffers and children (immutable Arrow data,
    the same for every file with that many steps)."""
    ndim = len(shape)
    shape_col = pa.ListArray.from_arrays(uniform_offsets(n, ndim),
                                         pa.array(np.tile(np.asarray(shape, dtype=np.uint64), n), pa.uint64()),
                                         type=_TENSOR_TYPE.field("shape").type)
    names_type = _TENSOR_TYPE.field("names").type
    names = pa.nulls(n, type=names_type) if dim_names is None else \
        pa.array([list(dim_names) if ndim == len(dim_names) else None] * n, type=names_type)
    size = int(np.prod(shape))
    value_offsets = uniform_offsets(n, size)
    return (shape_col, names, value_offsets) + _union_parts(n)


def utf8(texts: list[str]) -> pa.Array:
    """Strings as Arrow utf8 (rerun takes it as is; its own conversion is per element)."""
    return pa.array([str(t) for t in texts], pa.utf8())


def stacked(values: list) -> np.ndarray | None:
    """``values`` as one float array, or ``None`` where they are ragged (or not numbers): the
    one-conversion fast path of the per-step diagnostics, with a step-by-step fallback."""
    try:
        return np.asarray(values, dtype=float)
    except (ValueError, TypeError):
        return None


def offsets(lengths: np.ndarray) -> np.ndarray:
    """Arrow list offsets (int32) of rows of ``lengths`` instances."""
    lengths = np.asarray(lengths)
    out = np.zeros(len(lengths) + 1, dtype=np.int32)
    np.cumsum(lengths, out=out[1:])
    return out


def strips(points: np.ndarray, lengths: np.ndarray | None = None, *,
           strip_offsets: pa.Array | None = None) -> pa.Array:
    """Line strips as rerun's ``LineStrip2D`` Arrow array: ``lengths[i]`` consecutive rows of
    ``points (M, 2)`` each (or ``strip_offsets``, the offsets of those lengths, built by the caller)."""
    flat = pa.array(np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1)))
    inner = pa.FixedSizeListArray.from_arrays(flat, type=_VEC2)
    offs = strip_offsets if strip_offsets is not None else pa.array(offsets(lengths))
    return pa.ListArray.from_arrays(offs, inner, type=LineStrip2DBatch._ARROW_DATATYPE)


def trail_index(n: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of the trails ``[max(0, i-k+1), i]`` for ``i < n``, flat, and their lengths."""
    i = np.arange(n)
    start = np.maximum(i - k + 1, 0)
    lengths = i - start + 1
    offs = offsets(lengths)[:-1]
    idx = np.arange(int(lengths.sum())) - np.repeat(offs, lengths) + np.repeat(start, lengths)
    return idx, lengths


_SERIALS = itertools.count()


_UNIFORM_OFFSETS: dict[tuple[int, int], pa.Array] = {}


def uniform_offsets(rows: int, per_row: int) -> pa.Array:
    """The Arrow list offsets of ``rows`` rows of ``per_row`` instances each (int32), built once
    per shape and process (immutable; every file of an episode length has the same ones)."""
    key = (rows, per_row)
    hit = _UNIFORM_OFFSETS.get(key)
    if hit is None:
        if len(_UNIFORM_OFFSETS) > 4096:
            _UNIFORM_OFFSETS.clear()
        hit = _UNIFORM_OFFSETS[key] = pa.array(np.arange(rows + 1, dtype=np.int32) * np.int32(per_row))
    return hit


def one_row(flat: pa.Array) -> pa.ListArray:
    """``flat`` as the one row of a list column (a static component)."""
    return pa.ListArray.from_arrays(uniform_offsets(1, len(flat)), flat)


class StaticColumns:
    """Static components ready to send: ``(descriptor, one-row Arrow list)`` per component,
    converted once from an archetype or component batches (rerun's per-call conversion
    costs more than sending them)."""

    def __init__(self, batches, *, shared: bool = False):
        if hasattr(batches, "as_component_batches"):
            batches = batches.as_component_batches()
        self.columns = [(b.component_descriptor(), one_row(b.as_arrow_array())) for b in batches]
        self.shared = shared
        """the same object in every file (a cached style or map): its chunk is cached too"""
        self.serial = next(_SERIALS)
        """unique in the process (unlike ``id``, never reused): a key of cached chunks"""

    @classmethod
    def of(cls, columns: list[tuple[object, pa.Array]]) -> StaticColumns:
        """From ``(descriptor, flat Arrow array)`` pairs built by the caller."""
        out = cls(())
        out.columns = [(d, one_row(a)) for d, a in columns]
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
    return Column(descriptor, pa.ListArray.from_arrays(uniform_offsets(n, k), flat.take(pa.array(np.tile(np.arange(k), n)))))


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
    if not any(v is None for v in col):
        return Rows(np.arange(1, len(col) + 1, dtype=np.int64), list(col))
    idx = [i for i, v in enumerate(col) if v is not None]
    return Rows(np.asarray(idx, dtype=np.int64) + 1, [col[i] for i in idx])


def with_clears(steps: np.ndarray, last: int) -> tuple[np.ndarray, np.ndarray]:
    """``steps`` (sorted, unique) plus each step right after a run of them (up to ``last``),
    and 1 / 0 per row: present / a clearing row."""
    steps = np.asarray(steps, dtype=np.int64)
    if steps.size == 0:
        return steps, np.zeros(0, dtype=np.int64)
    present = np.zeros(max(int(last), int(steps.max())) + 2, dtype=bool)
    present[steps] = True
    clear = np.zeros_like(present)
    clear[1:last + 1] = present[:last] & ~present[1:last + 1]
    rows = np.nonzero(present | clear)[0]
    return rows, present[rows].astype(np.int64)


def as_scalar(v) -> float | None:
    if isinstance(v, (bool, int, float, np.number, np.bool_)):
        return float(v)
    if isinstance(v, np.ndarray) and v.size == 1 and np.issubdtype(v.dtype, np.number):
        return float(v.reshape(()))
    return None


_PLAIN = frozenset({float, int, np.float64, np.float32, np.int64, np.int32, type(None)})


def numbers(col: list) -> np.ndarray:
    """A per-step scalar diagnostic as floats (NaN where missing); anything else is an error."""
    if set(map(type, col)) <= _PLAIN:
        return np.array(col, dtype=float)  # plain numbers and None (NaN): no per-value checks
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


def list_column(descriptor, values: pa.Array, lengths: np.ndarray | pa.Array | None = None, *,
                per_row: int = 1) -> Column:
    """``values`` (flat Arrow array) cut into rows of ``lengths`` instances (without ``lengths``,
    ``per_row`` instances in every row: those offsets are built once per row count). ``lengths``
    may be an Arrow array of ready offsets (:func:`offsets`), for columns that share them."""
    if isinstance(lengths, pa.Array):
        return Column(descriptor, pa.ListArray.from_arrays(lengths, values))
    if lengths is None:
        offs = uniform_offsets(len(values) // per_row, per_row)
    else:
        offs = pa.array(offsets(lengths))
    return Column(descriptor, pa.ListArray.from_arrays(offs, values))


_SHARED_CHUNKS: dict[tuple, list] = {}
"""``(entity, serials) per entity -> chunks`` of shared static columns (see :meth:`ChunkBatches.shared_chunks`)"""


def _chunk(path: str, index: list, columns: dict):
    """One rerun chunk of ``path``: ``index`` (time columns; none for static data) and
    ``columns`` (``component -> (descriptor, Arrow list array)``), through rerun's
    ``Chunk.from_columns``."""
    import rerun as rr

    return rr.chunk.Chunk.from_columns(path, index, [Column(d, arr) for d, arr in columns.values()])


class ChunkBatches:
    """Every entity's columns of one file, sent as one chunk per entity and kind.

    Calling ``send_columns`` / ``log`` once per entity costs ~0.3 ms of CPU each
    (rerun's Python conversion and one native call); here every entity's columns
    are gathered (Arrow arrays built by the caller), each becomes one chunk with
    ``rerun.chunk.Chunk.from_columns`` (no conversion: about a third cheaper than
    cutting record batches with ``Chunk.from_record_batch``), and one
    ``rr.send_chunks`` sends them all.
    """

    def __init__(self, timelines: Timelines):
        self.timelines = timelines
        self.static_columns: dict[str, dict[str, tuple[object, pa.Array]]] = {}
        self.shared_static: dict[str, list[StaticColumns]] = {}
        self.groups: dict[tuple[str, bytes], tuple[np.ndarray, dict[str, tuple[object, pa.Array]]]] = {}

    def add_static(self, path: str, batches) -> None:
        """``batches``: :class:`StaticColumns`, an archetype or component batches."""
        if not isinstance(batches, StaticColumns):
            batches = StaticColumns(batches)
        if batches.shared:
            self.shared_static.setdefault(path, []).append(batches)
            return
        cols = self.static_columns.setdefault(path, {})
        for d, arr in batches.columns:
            cols[d.component] = (d, arr)

    def add(self, path: str, rows: np.ndarray, columns) -> None:
        rows = np.asarray(rows, dtype=np.int64)
        _, cols = self.groups.setdefault((path, rows.tobytes()), (rows, {}))
        for c in columns:
            d = c.component_descriptor()
            arr = c.as_arrow_array()
            if len(arr) != len(rows):
                raise ValueError(f"{path}: {d.component} has {len(arr)} rows for {len(rows)} steps")
            cols[d.component] = (d, arr)

    def chunks(self) -> list:
        """The chunks of everything added: the shared static ones (cached), then one per
        static entity, then one per temporal entity and set of rows."""
        out = list(self.shared_chunks())
        out += [_chunk(path, [], cols) for path, cols in self.static_columns.items()]
        out += [_chunk(path, self.timelines.at(rows), cols) for (path, _), (rows, cols) in self.groups.items()]
        return out

    def shared_chunks(self) -> list:
        """The chunks of the shared static columns (:attr:`StaticColumns.shared`: the map, the
        styles), built once per combination and process and re-sent to every file that has it."""
        if not self.shared_static:
            return []
        key = tuple((p, tuple(c.serial for c in cols)) for p, cols in sorted(self.shared_static.items()))
        hit = _SHARED_CHUNKS.get(key)
        if hit is None:
            hit = [_chunk(p, [], {d.component: (d, arr) for o in objs for d, arr in o.columns})
                   for p, objs in sorted(self.shared_static.items())]
            if len(_SHARED_CHUNKS) > 256:
                _SHARED_CHUNKS.clear()
            _SHARED_CHUNKS[key] = hit
        return hit

    def send(self, rec) -> None:
        import rerun as rr

        rr.send_chunks(self.chunks(), recording=rec)


_VEC2 = pa.list_(pa.field("item", pa.float32(), nullable=False), 2)


def vec2_column(descriptor, xy: np.ndarray, lengths: np.ndarray | pa.Array | None = None) -> Column:
    """2-D points ``(M, 2)`` (positions, origins, vectors) as a component column: ``lengths[i]``
    points in row ``i`` (one point per row without ``lengths``; see :func:`list_column`)."""
    flat = pa.array(np.ascontiguousarray(np.asarray(xy, dtype=np.float32).reshape(-1)))
    points = pa.FixedSizeListArray.from_arrays(flat, type=_VEC2)
    return list_column(descriptor, points, lengths)


def text_column(descriptor, texts: list[str]) -> Column:
    """One string per row (a TextLog's text or level, a TextDocument's text)."""
    return list_column(descriptor, utf8(texts))
