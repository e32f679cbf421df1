"""Time margins of the crossing decision, read from the ego's observation.

Against a target that holds its speed, the ego has two ways through the
conflict: *go* — be out of the conflict window before the target enters it —
or *yield* — enter it only after the target has left. Two margins say how
much room each way still has (both in seconds, positive = that way is open):

``go margin``
    the target's entry time into its window minus the ego's exit time from
    its own window when the ego accelerates as hard as it can (speed capped),
    i.e. ``t_in^T - t_out^E(a_max)``;
``yield margin``
    when the ego can no longer stop before its window: its entry time when it
    brakes as hard as it can minus the target's exit time,
    ``t_in^E(a_min) - t_out^T``; while it can still stop, the *slack*: how long
    it can hold its speed before it must brake to stop short of the window,
    ``(x_entry - v^2 / (2|a_min|)) / v``.

With a jerk-limited actuator (``world.ego.jerk_limit_mps3 = J``) full throttle or
full braking is reached only after a ramp from the current acceleration ``a0``
(``OWN_ACCEL``), one step of ``J dt`` at a time. A ramp of ``n = |a1 - a0| / (J dt)``
steps changes the speed as much as holding ``a0`` for ``tau = (n - 1) dt / 2`` and
then ``a1`` (the ramp's accelerations ``a0 + k J dt``, ``k = 1..n``, summed), so the
margins hold ``a0`` for that equivalent delay first.

The windows are :meth:`envs.world.IntersectionWorld.conflict_windows`: the
stretch of each path on which the two footprints can touch. The target is
assumed to hold its speed (``target_accel=False``) or its observed acceleration
(``OTHER_ACCEL``, speed clipped to ``[0, target_v_cap]``; ``target_accel=True``) — the
margins are *features* of the state, not a prediction. Holding its speed, a braking
target shows a growing go margin and one that accelerates into the gap a falling one,
a step at a time; holding its acceleration, the margins show at once where that
motion leads (a target that would stop short of its window counts as never entering
it: the go margin is large but finite, the yield side open).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from envs import observation as O
from envs.kinematics import advance

INF = math.inf
_V_FLOOR = 1e-3  # m/s: speeds below this count as this, so no time divides by zero


@dataclass(frozen=True)
class MarginGeometry:
    """What the margins need to know about the world (m, m/s, m/s^2)."""

    ego_before_m: float
    ego_after_m: float
    target_before_m: float
    target_after_m: float
    ego_a_max: float
    ego_a_min: float
    ego_v_cap: float
    ego_jerk_mps3: float | None = None
    """the ego actuator's jerk limit (None: the acceleration jumps to the command)"""
    dt_s: float = 0.1
    target_v_cap: float = INF
    """the target's speed cap (m/s): a predicted accelerating target stops gaining speed there"""

    @classmethod
    def from_world(cls, world) -> "MarginGeometry":
        w = world.conflict_windows()
        acc = world.accelerations["ego"]
        return cls(w["ego"][0], w["ego"][1], w["target"][0], w["target"][1],
                   float(acc.max()), float(acc.min()), float(world.vehicles["ego"].max_speed_mps),
                   world.vehicles["ego"].jerk_limit_mps3, world.cfg.dt_s,
                   float(world.vehicles["target"].max_speed_mps))

    def delay_s(self, a0: float, a1: float) -> float:
        """How long the ramp from ``a0`` to ``a1`` counts as holding ``a0`` (module docstring)."""
        if self.ego_jerk_mps3 is None:
            return 0.0
        return max(0.0, (abs(a1 - a0) / self.ego_jerk_mps3 - self.dt_s) / 2.0)


def _hold(x: float, v: float, a0: float, tau: float, v_cap: float) -> tuple[float, float, float]:
    """Hold ``a0`` for ``tau`` (at most until ``x`` metres are covered): ``(time, distance, speed)``."""
    if tau <= 0.0:
        return 0.0, 0.0, v
    t = min(tau, time_to_travel(x, v, a0, v_cap))
    ds, v1 = advance(v, a0, t, v_cap)
    return t, ds, v1


def ramped_time(x: float, v: float, a0: float, a1: float, g: MarginGeometry) -> float:
    """:func:`time_to_travel` of ``x`` metres at ``a1`` reached by a jerk-limited ramp from ``a0``."""
    t0, ds, v1 = _hold(x, v, a0, g.delay_s(a0, a1), g.ego_v_cap)
    if ds >= x - 1e-12:
        return t0
    return t0 + time_to_travel(x - ds, v1, a1, g.ego_v_cap)


def ramped_stop(v: float, a0: float, g: MarginGeometry) -> float:
    """Stopping distance (m) at the strongest braking, reached by a ramp from ``a0``."""
    _, ds, v1 = _hold(math.inf, v, a0, g.delay_s(a0, g.ego_a_min), g.ego_v_cap)
    return ds + v1 * v1 / (2.0 * -g.ego_a_min)


def time_to_travel(x: float, v: float, a: float, v_cap: float) -> float:
    """Time to cover ``x >= 0`` metres from speed ``v`` holding acceleration ``a``
    (speed clipped to ``[0, v_cap]``); ``inf`` if the vehicle stops first."""
    if x <= 0.0:
        return 0.0
    if a > 0.0:
        t_cap = max(v_cap - v, 0.0) / a
        x_cap = v * t_cap + 0.5 * a * t_cap * t_cap
        if x <= x_cap:
            return (-v + math.sqrt(v * v + 2.0 * a * x)) / a
        return t_cap + (x - x_cap) / v_cap
    if a == 0.0:
        return x / v if v > 0.0 else INF
    disc = v * v + 2.0 * a * x
    if disc < 0.0:
        return INF
    return (v - math.sqrt(disc)) / -a


@dataclass(frozen=True)
class Margins:
    go_s: float
    """go margin (s); +inf when there is no conflict left (target past or stopped short, or ego past)"""
    can_stop: bool
    """the ego can still stop before its window"""
    yield_s: float
    """yield margin (s) when it cannot stop; -inf once it is inside its window"""
    slack_s: float
    """while it can stop: how long it may hold its speed before it must brake (s)"""
    flow_s: float = INF
    """while it can stop: its entry time into its window holding its current acceleration minus
    the target's exit time (s; positive: it would arrive after the target has left, so it need
    not stop; +inf with nothing in the way). :mod:`agents.shield` reads it; the state does not"""


_FAR_S = 1e3  # s: the entry time of a target predicted to stop short of its window


def _target_times(d_t: float, v_t: float, a_t: float, g: MarginGeometry) -> tuple[float, float]:
    """The target's entry and exit times of its window holding ``a_t`` (speed in ``[0, cap]``)."""
    t_in = time_to_travel(max(d_t - g.target_before_m, 0.0), v_t, a_t, g.target_v_cap)
    if t_in == INF:  # it stops short: never in the way
        return _FAR_S, -INF
    return t_in, time_to_travel(d_t + g.target_after_m, v_t, a_t, g.target_v_cap)


def margins(obs, g: MarginGeometry, stopped_speed_mps: float = 1.0, target_accel: bool = False) -> Margins:
    """The margins of one ego observation (layout :mod:`envs.observation`); ``target_accel``:
    the target holds its observed acceleration rather than its speed (module docstring)."""
    d_e, v_e = float(obs[O.OWN_TO_CONFLICT]), float(obs[O.OWN_SPEED])
    a0 = float(obs[O.OWN_ACCEL]) if g.ego_jerk_mps3 is not None else 0.0
    x_out = d_e + g.ego_after_m
    x_in = d_e - g.ego_before_m
    present = obs[O.OTHER_PRESENT] >= 0.5
    d_t, v_t = float(obs[O.OTHER_TO_CONFLICT]), float(obs[O.OTHER_SPEED])
    target_gone = not present or d_t + g.target_after_m <= 0.0
    target_stopped = present and v_t < stopped_speed_mps and d_t - g.target_before_m > 0.0
    if x_out <= 0.0 or target_gone or target_stopped:
        go = INF
        t_out_t = -INF
    else:  # (a target stopped inside its window blocks it: its exit time is huge)
        v_t = max(v_t, _V_FLOOR)
        if target_accel:
            t_in_t, t_out_t = _target_times(d_t, v_t, float(obs[O.OTHER_ACCEL]), g)
        else:
            t_in_t = max(d_t - g.target_before_m, 0.0) / v_t
            t_out_t = (d_t + g.target_after_m) / v_t
        go = t_in_t - ramped_time(x_out, v_e, a0, g.ego_a_max, g)
    if x_in <= 0.0:
        return Margins(go, False, -INF, 0.0)
    stop_dist = ramped_stop(v_e, a0, g)
    if stop_dist < x_in:
        slack = (x_in - stop_dist) / v_e if v_e > 0.0 else INF
        flow = INF if t_out_t == -INF else time_to_travel(x_in, v_e, a0, g.ego_v_cap) - t_out_t
        return Margins(go, True, INF, slack, flow)
    return Margins(go, False, ramped_time(x_in, v_e, a0, g.ego_a_min, g) - t_out_t, 0.0)
