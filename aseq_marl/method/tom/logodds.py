"""The logit and the logistic sigmoid on floats, shared by the network, the filter and eq18."""

from __future__ import annotations

import math

from aseq_marl.model.ops import SCALAR


def _logit(p: float) -> float:
    return math.log(p) - math.log1p(-p)


_sigmoid = SCALAR.sigmoid  # the float backend's logistic (aseq_marl.model.ops), written once
