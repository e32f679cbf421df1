"""Reading recordings back: entities (:func:`read_recording`) and summaries (``aseq replay --print``)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pyarrow as pa
import rerun as rr

from aseq_marl.recording.scene import SIM_TIME, STEP


@dataclass
class EntityData:
    """One entity of a recording, as read back: static components, and the
    temporal rows sorted by ``step`` (each component: one Python value per row,
    a list of its instances; tensors decoded to numpy arrays)."""

    static: dict[str, list] = field(default_factory=dict)
    steps: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    sim_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    columns: dict[str, list] = field(default_factory=dict)


def decode_column(col: pa.Array) -> list:
    value_type = col.type.value_type if pa.types.is_list(col.type) else None
    if value_type is not None and pa.types.is_struct(value_type) and \
            {value_type.field(i).name for i in range(value_type.num_fields)} >= {"shape", "buffer"}:
        out = []
        for row in col:
            if not row.is_valid:
                out.append(None)
                continue
            tensors = []
            st = row.values
            for j in range(len(st)):
                shape = [int(d) for d in st.field("shape")[j].values.to_numpy()]
                buf = st.field("buffer")[j].value.values.to_numpy(zero_copy_only=False)
                tensors.append(np.asarray(buf).reshape(shape))
            out.append(tensors)
        return out
    return col.to_pylist()


def read_recording(path: str | os.PathLike) -> dict[str, EntityData]:
    """Every entity of the first recording in an ``.rrd`` file, read with
    rerun's own reader (``rerun.chunk.RrdReader(path).store()``; files without
    a footer fall back to ``.stream()``). Keys are entity paths without the
    leading ``/``."""
    reader = rr.chunk.RrdReader(str(path))
    try:
        stream = reader.store().stream()
    except RuntimeError:  # no footer/manifest
        stream = reader.stream()
    parts: dict[str, list] = {}
    out: dict[str, EntityData] = {}
    for chunk in stream:
        ent = chunk.entity_path.lstrip("/")
        data = out.setdefault(ent, EntityData())
        rb = chunk.to_record_batch()
        kinds = {f.name: (f.metadata or {}).get(b"rerun:kind", b"").decode() for f in rb.schema}
        comps = {name: decode_column(rb.column(name)) for name, kind in kinds.items() if kind == "data"}
        if chunk.is_static:
            for name, vals in comps.items():
                data.static[name] = vals[-1] if vals else None
            continue
        n = rb.num_rows
        steps = rb.column(STEP).to_numpy() if STEP in kinds else np.full(n, -1)
        if SIM_TIME in kinds:
            sim = rb.column(SIM_TIME).cast(pa.int64()).to_numpy(zero_copy_only=False) / 1e9
        else:
            sim = np.full(n, np.nan)
        parts.setdefault(ent, []).append((np.asarray(steps), np.asarray(sim, dtype=float), comps, n))
    for ent, chunks in parts.items():
        data = out[ent]
        steps = np.concatenate([c[0] for c in chunks])
        sim = np.concatenate([c[1] for c in chunks])
        names = sorted({k for c in chunks for k in c[2]})
        cols = {k: [v for c in chunks for v in (c[2][k] if k in c[2] else [None] * c[3])] for k in names}
        order = np.argsort(steps, kind="stable")
        data.steps, data.sim_time_s = steps[order], sim[order]
        data.columns = {k: [v[i] for i in order] for k, v in cols.items()}
    return out


def style_of(ent: EntityData, component: str) -> list | None:
    """A style component of an entity (``"SeriesLines:names"``, ``"LineStrips2D:colors"``, ...):
    its static value, else its value in the first row that has it (the writer sends styles in
    every row of an entity's one chunk); ``None`` if the entity has none."""
    if component in ent.static:
        return ent.static[component]
    return next((v for v in ent.columns.get(component, ()) if v is not None), None)


def series(data: Mapping[str, EntityData], path: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The time series of a plot entity as read back (:func:`read_recording`):
    ``{series name: (steps, values)}``, each with only the rows that hold it.

    A plot entity holds one Scalars instance per series, named by its
    ``SeriesLines:names`` (:func:`style_of`: in every row, or static in older
    files); a row without the last instances has no value for them (e.g.
    ``plots/speed`` after a vehicle left). Where the writer had to
    give each series an entity of its own (``path/<name>``), those are read
    instead.
    """
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    ent = data.get(path)
    if ent is not None and "Scalars:scalars" in ent.columns:
        names = list(style_of(ent, "SeriesLines:names") or [])
        rows = ent.columns["Scalars:scalars"]
        width = max((len(r or ()) for r in rows), default=0)
        names += [f"{path.rsplit('/', 1)[-1]}[{i}]" for i in range(len(names), width)]
        for i, name in enumerate(names[:width]):
            have = np.array([r is not None and len(r) > i for r in rows], dtype=bool)
            out[name] = (ent.steps[have], np.array([r[i] for r, h in zip(rows, have) if h], dtype=float))
    prefix = path + "/"
    for child in sorted(k for k in data if k.startswith(prefix) and "/" not in k[len(prefix):]):
        for name, sv in series(data, child).items():
            out.setdefault(name, sv)
    return out


def summarize_recording(path: str | os.PathLike) -> dict:
    """What an ``.rrd`` file holds (``aseq replay --print``).

    Returns
    -------
    dict with ``path``, ``bytes``, ``application_id``, ``recording_id``,
    ``recording_name``, ``footer`` (False for a file without footer/manifest),
    ``entity_paths`` (sorted), ``rows`` (temporal rows per entity), ``steps``
    (the largest ``step``: env steps after the initial state), ``duration_s``
    (the largest ``sim_time``), ``meta`` (the static episode facts under
    ``meta``) and ``events`` (``{"step", "sim_time_s", "level", "text"}`` of
    every text event, decisions included, in step order).
    """
    path = Path(path)
    reader = rr.chunk.RrdReader(str(path))
    recs = reader.recordings()
    footer = True
    try:
        reader.store()
    except RuntimeError:
        footer = False
    data = read_recording(path)
    props = data.get("__properties", EntityData()).static
    name = props.get("RecordingInfo:name")
    entities = sorted(k for k in data if not k.startswith("__"))
    temporal = {k: len(v.steps) for k, v in data.items() if not k.startswith("__") and len(v.steps)}
    all_steps = [int(v.steps.max()) for v in data.values() if len(v.steps)]
    all_times = [float(np.nanmax(v.sim_time_s)) for v in data.values() if len(v.sim_time_s) and
                 np.isfinite(v.sim_time_s).any()]
    events = []
    for ent in entities:
        if ent != "events" and not ent.startswith("events/"):
            continue
        d = data[ent]
        texts, levels = d.columns.get("TextLog:text", []), d.columns.get("TextLog:level", [])
        for i, t in enumerate(texts):
            lv = levels[i][0] if i < len(levels) and levels[i] else "INFO"
            events.append({"step": int(d.steps[i]), "sim_time_s": float(d.sim_time_s[i]), "level": lv,
                           "text": t[0] if t else ""})
    events.sort(key=lambda e: e["step"])
    meta_static = data.get("meta", EntityData()).static
    meta = {k: (v[0] if isinstance(v, list) and len(v) == 1 else v) for k, v in meta_static.items()
            if k != "TextDocument:text" and k != "TextDocument:media_type"}
    return {"path": str(path), "bytes": path.stat().st_size,
            "application_id": recs[0].application_id if recs else None,
            "recording_id": recs[0].recording_id if recs else None,
            "recording_name": name[0] if isinstance(name, list) and name else name,
            "footer": footer, "entity_paths": entities, "rows": temporal,
            "steps": max(all_steps) if all_steps else 0, "duration_s": max(all_times) if all_times else 0.0,
            "meta": meta, "events": events}


def format_summary(summary: Mapping[str, Any], *, decisions: bool = False) -> str:
    """Human-readable text of :func:`summarize_recording` (``decisions``: list every DEBUG decision too)."""
    lines = [f"{summary['path']}  ({summary['bytes']:,} bytes{'' if summary['footer'] else ', NO FOOTER'})",
             f"recording: {summary['recording_name']}  (application {summary['application_id']}, "
             f"id {summary['recording_id']})",
             f"steps: {summary['steps']}   duration: {summary['duration_s']:.2f} s"]
    meta = summary.get("meta") or {}
    if meta:
        lines.append("episode: " + ", ".join(f"{k}={v}" for k, v in meta.items()))
    lines.append(f"entities ({len(summary['entity_paths'])}):")
    rows = summary.get("rows", {})
    for ent in summary["entity_paths"]:
        lines.append(f"  {ent}" + (f"  [{rows[ent]} rows]" if ent in rows else "  [static]"))
    shown = [e for e in summary["events"] if decisions or e["level"] != "DEBUG"]
    hidden = len(summary["events"]) - len(shown)
    lines.append(f"events ({len(shown)}" + (f", {hidden} decisions not shown" if hidden else "") + "):")
    for e in shown:
        lines.append(f"  step {e['step']:4d}  t={e['sim_time_s']:6.2f} s  {e['level']:<5}  {e['text']}")
    return "\n".join(lines)
