"""Per-step values taken out of an :class:`aseq_marl.episode.EpisodeLog` for the writer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aseq_marl.episode import EpisodeLog


@dataclass
class _Rows:
    """Per-step diagnostics of one key: the steps that have a value, and the values."""

    steps: np.ndarray
    values: list


def _on_map(log: EpisodeLog, agent: str) -> np.ndarray:
    """The states in which ``agent`` is drawn: while alive, and the state in
    which it left the map (``EpisodeLog.on_map`` where the log has it)."""
    if hasattr(log, "on_map"):
        return np.asarray(log.on_map(agent), dtype=bool)
    alive = log.vehicles[agent]["alive"].astype(bool)
    return alive | np.concatenate([[True], alive[:-1]])


def _present(col: list) -> _Rows:
    idx = [i for i, v in enumerate(col) if v is not None]
    return _Rows(np.asarray(idx, dtype=np.int64) + 1, [col[i] for i in idx])


def _with_clears(steps: np.ndarray, last: int) -> tuple[np.ndarray, np.ndarray]:
    """``steps`` plus each step right after a run of them (up to ``last``), and
    1 / 0 per row: present / a clearing row."""
    steps = np.asarray(steps, dtype=np.int64)
    after = np.setdiff1d(steps + 1, steps)
    after = after[after <= last]
    rows = np.union1d(steps, after)
    return rows, np.isin(rows, steps).astype(np.int64)


def _as_scalar(v) -> float | None:
    if isinstance(v, (bool, int, float, np.number, np.bool_)):
        return float(v)
    if isinstance(v, np.ndarray) and v.size == 1 and np.issubdtype(v.dtype, np.number):
        return float(v.reshape(()))
    return None


def _numbers(col: list) -> np.ndarray:
    """A per-step scalar diagnostic as floats (NaN where missing); anything else is an error."""
    out = np.full(len(col), np.nan)
    for i, v in enumerate(col):
        if v is None:
            continue
        x = _as_scalar(v)
        if x is None:
            raise TypeError(f"expected a number at step {i + 1}, got {type(v).__name__}")
        out[i] = x
    return out
