"""The ToM reward of eq18 (:func:`tom_reward`)."""

from __future__ import annotations

import math

import numpy as np

from aseq_marl.method.tom.logodds import _sigmoid
from aseq_marl.model.ops import SCALAR


def tom_reward(a_ego: float, p_malicious: float, epsilon: float, ops=SCALAR) -> float:
    """``R_ToM = sigmoid(-epsilon * a_ego * P_malicious)`` (paper eq18), in (0, 1).

    Parameters
    ----------
    a_ego : the ego's chosen acceleration (m/s^2)
    p_malicious : the belief that the target is malicious, in [0, 1]
    epsilon : sensitivity (1/(m/s^2), > 0)

    For ``a_ego > 0`` the reward falls as the belief rises; at ``P = 0`` it is
    0.5 whatever the acceleration. Stable for any finite input (no overflow).
    With ``ops=ARRAY`` (:mod:`aseq_marl.model.ops`) ``a_ego`` and ``p_malicious`` may be arrays.
    """
    if ops is not SCALAR:
        if not (np.all((0.0 <= p_malicious) & (p_malicious <= 1.0)) and epsilon > 0 and math.isfinite(epsilon)):
            raise ValueError("p_malicious must lie in [0, 1] and epsilon be a positive finite number")
        sigmoid = ops.sigmoid
    else:
        _check(a_ego, p_malicious, epsilon)
        sigmoid = _sigmoid
    return sigmoid(-epsilon * a_ego * p_malicious)


def _check(a_ego, p_malicious, epsilon) -> None:
    if not 0.0 <= p_malicious <= 1.0:
        raise ValueError(f"p_malicious must lie in [0, 1], got {p_malicious!r}")
    if not (epsilon > 0 and math.isfinite(epsilon)):
        raise ValueError(f"epsilon must be a positive finite number, got {epsilon!r}")
    if not math.isfinite(a_ego):
        raise ValueError(f"a_ego must be finite, got {a_ego!r}")
