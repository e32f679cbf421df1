"""Learning-curve analysis shared by every learner (the ASEQ table and the torchrl baselines)."""

from __future__ import annotations

import numpy as np


def plateau_index(returns, window: int, fraction: float = 0.95) -> int | None:
    """Index (into ``returns``) of the last episode of the first ``window``-episode moving
    average that has made ``fraction`` of the average's total change from its first to its
    last value: where the curve plateaus. None if the curve is shorter than two windows or flat."""
    if len(returns) < 2 * window:
        return None
    ma = np.convolve(returns, np.ones(window) / window, mode="valid")
    change = ma[-1] - ma[0]
    if abs(change) < 1e-9:
        return None
    reached = np.nonzero((ma - ma[0]) / change >= fraction)[0]
    return int(reached[0] + window - 1) if reached.size else None
