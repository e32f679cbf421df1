"""Lawful traffic: the drivers the env moves itself (role ``traffic``).

The default driver, ``idm``, follows the car ahead with the Intelligent Driver Model and
yields at conflicts by the junction's priority rule:

**Car following** (Treiber, Hennecke & Helbing 2000). With desired speed ``v0``, time
headway ``T``, jam distance ``s0``, maximum acceleration ``a`` and comfortable deceleration
``b`` (:class:`aseq_marl.model.config.TrafficConfig`), a driver at speed ``v`` with a gap
``g`` (bumper to bumper) to a leader ``dv`` slower accelerates at

    a_idm = a (1 - (v / v0)^delta - (s*(v, dv) / g)^2),   s* = s0 + max(0, v T + v dv / (2 sqrt(a b)))

The leader is the nearest vehicle ahead on a stretch of lane both drive (a queue on one
approach, or the exit or ring after a merge); with none, the interaction term is 0.

**The priority rule** (first come, first served, queues inherit). Each vehicle has a
priority key, smaller first:

* a vehicle that is *committed* — its front has reached the junction, or it can no longer
  stop before the entry line at the strongest braking of its action set — has key
  ``-1000 + its time to clear``: circulating and crossing vehicles go first;
* any other vehicle has its time to reach the entry line at its current speed (at least
  1 m/s), raised to the key of any vehicle ahead of it in its lane (a follower never ranks
  before its leader); ties go to the lower vehicle index.

An uncommitted driver yields to a vehicle of smaller key it crosses or merges with, unless
that vehicle has already cleared the conflict point or will reach it only after the driver
has cleared it with ``critical_gap_s`` to spare (gap acceptance): it then brakes for a
standstill with its front at the entry line (IDM towards a stopped leader there).

**No deadlock.** Every wait — yielding, and following a leader — is towards a vehicle of
strictly smaller key (keys along a lane increase backwards), so waits form no cycle; the
vehicle of smallest key waits for committed vehicles only, and those drive on through the
junction. A four-way simultaneous arrival resolves in index order
(``tests/envs/test_drivers.py``).

Agents (egos and targets) are ranked by the same keys, so traffic yields to them by the
rule, but they are not bound by it: a malicious target may take a priority it does not
have, and a committed traffic vehicle does not brake for it.
"""

from __future__ import annotations

import numpy as np

from aseq_marl.model.config import TrafficConfig
from envs.core import KINDS, Fleet

CROSSING, MERGING, FOLLOWING = (KINDS.index(k) for k in ("crossing", "merging", "following"))
COMMITTED_KEY = -1000.0
"""priority key offset of a committed vehicle (it goes first)"""
DRIVERS = ("idm",)
"""driver names a traffic vehicle may give as its ``behavior``"""


def idm(tc: TrafficConfig, v, gap, dv):
    """The IDM acceleration (module docstring) at speed ``v`` with ``gap`` (m, inf: free road)
    to a leader ``dv`` slower (m/s). Arrays."""
    a, b = tc.max_accel_mps2, tc.comfort_decel_mps2
    free = 1.0 - (v / tc.desired_speed_mps) ** tc.exponent
    s_star = tc.min_gap_m + np.maximum(0.0, v * tc.time_headway_s + v * dv / (2.0 * np.sqrt(a * b)))
    with np.errstate(divide="ignore", invalid="ignore"):
        inter = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 1e-3)) ** 2, 0.0)
    return a * (free - inter)


def _stretches(fleet: Fleet):
    """The rows ``(lo, hi, off)`` of :attr:`envs.core.Fleet.shared` that hold a stretch for some
    pair (a row that is NaN throughout changes no gap and no conflict point)."""
    return [row for row in fleet.shared if not np.isnan(row[2]).all()]


def leaders(fleet: Fleet, s, v, alive):
    """``(gap, dv, ahead)``: each vehicle's gap (m) to its leader and the leader's speed deficit,
    and ``ahead[b, i, j]``: j drives ahead of i on a lane both use."""
    si = s[:, :, None]
    gap = np.full(fleet.kind.shape, np.inf)
    both = alive[:, None, :] & alive[:, :, None]
    for lo, hi, off in _stretches(fleet):
        pos = s[:, None, :] + off  # j's arc length in i's coordinates
        with np.errstate(invalid="ignore"):
            on = (both & ~np.isnan(off) & (pos > si) & (pos >= lo)
                  & (si <= hi + 2 * fleet.half_length[:, :, None]) & (pos <= hi + 2 * fleet.half_length[:, None, :]))
        gap = np.minimum(gap, np.where(on, pos - si - fleet.half_length[:, :, None] - fleet.half_length[:, None, :], np.inf))
    ahead = np.isfinite(gap)
    j = np.argmin(gap, axis=-1)
    g = np.take_along_axis(gap, j[..., None], -1)[..., 0]
    vj = np.take_along_axis(v, j, -1)
    return g, np.where(np.isfinite(g), v - vj, 0.0), ahead


def _next_conflict(fleet: Fleet, s, pair):
    """``(s_ij, s_ji)`` of the pairs ``pair`` (index arrays ``(b, i, j)``, 1-D): the arc lengths on
    i's and on j's route of the next conflict point of i with j: the crossing point, or the start
    of the next shared stretch ahead of i."""
    b, i, j = pair
    s_ij, s_ji = fleet.s_conflict[b, i, j], fleet.s_conflict[b, j, i]
    si = (s - fleet.half_length)[b, i]
    stretches = [(lo[b, i, j], off[b, i, j]) for lo, _, off in _stretches(fleet)]
    best = np.full(s_ij.shape, np.inf)
    for lo, off in stretches:
        with np.errstate(invalid="ignore"):
            take = ~np.isnan(lo) & (lo >= si) & (lo < best)
        s_ij, s_ji, best = np.where(take, lo, s_ij), np.where(take, lo - off, s_ji), np.where(take, lo, best)
    return s_ij, s_ji


def priority(fleet: Fleet, s, v, alive, a_min: float, tc: TrafficConfig, ahead=None):
    """``(key, committed)``: each vehicle's priority key (module docstring) and whether it is
    committed (``ahead``: :func:`leaders`'s, if known)."""
    to_line = fleet.s_entry - s
    brake = np.maximum(-a_min, 1e-6)
    committed = (to_line <= 0.0) | (v * v / (2.0 * brake) > to_line)
    to_clear = np.maximum(fleet.s_clear - s, 0.0) / np.maximum(v, 1.0)
    key = np.where(committed, COMMITTED_KEY + to_clear, np.maximum(to_line, 0.0) / np.maximum(v, 1.0))
    if ahead is None:
        _, _, ahead = leaders(fleet, s, v, alive)
    inherited = np.where(ahead & ~committed[:, :, None], key[:, None, :], -np.inf).max(axis=-1)
    key = np.where(committed, key, np.maximum(key, inherited))
    return np.where(alive, key, np.inf), committed


def lawful_accel(fleet: Fleet, s, v, alive, tc: TrafficConfig, a_range: tuple[float, float]) -> np.ndarray:
    """``(B, N)`` the ``idm`` driver's acceleration for every vehicle (the env applies it to its
    traffic only), clipped to ``a_range`` (m/s^2)."""
    B, N = s.shape
    gap, dv, ahead = leaders(fleet, s, v, alive)
    acc = idm(tc, v, gap, dv)
    key, committed = priority(fleet, s, v, alive, a_range[0], tc, ahead)
    idx = np.arange(N)
    kj, ki = key[:, None, :], key[:, :, None]
    first = (kj < ki) | ((kj == ki) & (idx[None, :] < idx[:, None]))  # [b, i, j]: j goes before i
    kind = fleet.kind
    conflict = (kind == CROSSING) | (kind == MERGING)
    # the pairs where i may have to yield to j; the gap acceptance is computed for those only
    b, i, j = np.nonzero(conflict & first & alive[:, None, :] & ~committed[:, :, None])
    s_ij, s_ji = _next_conflict(fleet, s, (b, i, j))
    hl_i, hl_j = fleet.half_length[b, i], fleet.half_length[b, j]
    hw_i, hw_j = fleet.half_width[b, i], fleet.half_width[b, j]
    sj, vj = s[b, j], v[b, j]
    si, vi = s[b, i], v[b, i]
    with np.errstate(invalid="ignore"):
        # j is out of the way once its rear is past the conflict point by the jam distance
        j_clear = np.where(kind[b, i, j] == MERGING, sj - hl_j - s_ji > tc.min_gap_m, sj - hl_j - hw_i > s_ji + 0.5)
        t_j = np.maximum(s_ji - hl_j - hw_i - 1.0 - sj, 0.0) / np.maximum(vj, 0.1)
        d_i = np.maximum(s_ij + hl_i + hw_j + 1.0 - si, 0.0)
        a = tc.max_accel_mps2
        t_i = (np.sqrt(vi * vi + 2.0 * a * d_i) - vi) / a
        must = ~j_clear & (t_j < t_i + tc.critical_gap_s)
    yielding = np.zeros((B, N), dtype=bool)
    yielding[b[must], i[must]] = True
    stop = idm(tc, v, np.maximum(fleet.s_entry - s, 0.0), v)
    acc = np.where(yielding, np.minimum(acc, stop), acc)
    return np.clip(np.where(alive, acc, 0.0), a_range[0], a_range[1])
