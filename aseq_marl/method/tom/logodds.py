"""The logit and the logistic sigmoid on floats, shared by the network, the filter and eq18."""

from __future__ import annotations

import math


def _logit(p: float) -> float:
    return math.log(p) - math.log1p(-p)


def _sigmoid(z: float) -> float:
    if z >= 0.0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z)
    return e / (1.0 + e)
