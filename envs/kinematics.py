"""Longitudinal vehicle kinematics along a path (paper eq1–eq4).

A vehicle's state is ``(s, v, a)``: arc length along its path (m), speed
(m/s) and the acceleration applied over the last step (m/s^2). Over one
decision interval the chosen acceleration is held constant and speed is
clipped to ``[0, v_cap]`` *within* the interval: a braking vehicle stops and
stays stopped, an accelerating one saturates at its cap. Distances are exact
for that piecewise-constant-acceleration motion (no Euler error), which is
what makes the sub-step collision test and the one-step look-ahead of the
game consistent with the env.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aseq_marl.model.ops import ARRAY, SCALAR

_TINY = 1e-12


def advance(v, a, tau, v_cap, ops=SCALAR):
    """Distance travelled and speed after ``tau`` seconds at acceleration ``a``.

    Parameters
    ----------
    v : speed at the start (m/s), within ``[0, v_cap]``
    a : acceleration held over the interval (m/s^2)
    tau : elapsed time (s), ``>= 0``
    v_cap : speed cap (m/s)
    ops : math backend (:data:`aseq_marl.model.ops.SCALAR` or ``ARRAY``)

    Returns
    -------
    (ds, v_new) : distance (m, never negative) and speed (m/s, in [0, v_cap]).
    """
    v_free = v + a * tau
    ds_free = v * tau + 0.5 * a * tau * tau
    stopped = v_free < 0.0
    capped = v_free > v_cap
    v_new = ops.clip(v_free, 0.0, v_cap)
    if ops is SCALAR:
        if not (stopped or capped):
            return ds_free, v_new  # the usual step: neither stops nor saturates
    elif not (np.any(stopped) or np.any(capped)):
        return ds_free, v_new  # arrays where nobody stops or saturates (a planner's usual layer)
    # braking to a stop inside the interval: ds = v^2 / (2|a|)
    ds_stop = v * v / (2.0 * ops.maximum(-a, _TINY))
    # saturating at the cap after t_sat = (v_cap - v) / a
    t_sat = ops.clip((v_cap - v) / ops.maximum(a, _TINY), 0.0, tau)
    ds_sat = v * t_sat + 0.5 * a * t_sat * t_sat + v_cap * (tau - t_sat)
    ds = ops.where(stopped, ds_stop, ops.where(capped, ds_sat, ds_free))
    return ds, v_new


def advance_free(v, a, tau: float, v_cap: float, v_free: np.ndarray, ds_free: np.ndarray):
    """:func:`advance` (``ops=ARRAY``) on 1-D arrays ``v, a`` of one shape, from their free motion
    ``v_free = v + a * tau`` and ``ds_free = v * tau + 0.5 * a * tau * tau`` (the caller may have
    them from products computed once; the same values). Only the elements that stop or
    saturate go through :func:`advance` again: a planner's layer has many elements and few of
    them at a limit, and its limit formulas, divisions among them, cost several times the free
    motion. The same values, element by element."""
    stopped = v_free < 0.0
    capped = v_free > v_cap
    at = np.flatnonzero(stopped | capped)
    v_new = ARRAY.clip(v_free, 0.0, v_cap)
    if not at.size:
        return ds_free, v_new
    ds = ds_free.copy()
    ds[at] = advance(v[at], a[at], tau, v_cap, ARRAY)[0]
    return ds, v_new


@dataclass
class VehicleState:
    """Mutable kinematic state of one vehicle on its path."""

    s: float
    """arc length of the vehicle's centre along its path (m)"""
    v: float
    """speed (m/s)"""
    a: float = 0.0
    """acceleration applied over the last step (m/s^2)"""

    def copy(self) -> "VehicleState":
        return VehicleState(self.s, self.v, self.a)
