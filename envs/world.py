"""The worlds: layout, paths, conflict point, stepping and look-ahead.

:class:`World` is the simulation core shared by the PettingZoo env
(:mod:`envs.intersection`), the batched kernel (:mod:`envs.batched`), the game
look-ahead (:mod:`aseq_marl.method.reward`) and the oracle. It knows nothing
about agents or rewards, and nothing about a particular layout either: it is
built from the two vehicles' paths and the region whose entry and exit define
"entering" and "clearing". The layouts differ only there:

* :class:`IntersectionWorld` (``world.layout = "intersection"``, the paper's) —
  right-hand traffic, centre at the origin, x east, y north, one lane of width
  ``w`` per direction, intersection box ``|x|, |y| <= w``: the **ego** drives
  north in the northbound lane ``x = +w/2``; the **target** comes south in the
  southbound lane ``x = -w/2`` and turns left (east) on a quarter circle of
  radius ``1.5 w`` around ``(w, w)`` into the eastbound lane ``y = -w/2``.
* :class:`RoundaboutWorld` (``world.layout = "roundabout"``, the paper's §IV
  generalization test) — a single-lane roundabout around the origin,
  counter-clockwise (right-hand traffic): the ego enters from the south and
  leaves at the opposite (north) exit; the target enters from the north,
  circulates through the west and south, passes the ego's entry and leaves at
  the east exit. See its docstring for the dimensions and the "box".

:func:`make_world` picks the layout from the config. In both worlds the
conflict point is computed from the path geometry
(:func:`envs.geometry.conflict_point`), so a scenario (distances and times to
the conflict point, speeds, behaviour) means the same thing in either.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from aseq_marl.model.config import WorldConfig
from aseq_marl.model.ops import ARRAY, SCALAR
from aseq_marl.model.payoffs import Kin
from envs import core
from envs.geometry import Path, conflict_point, rectangle_gap
from envs.kinematics import VehicleState, advance
from envs.routes import Junction

AGENTS = ("ego", "target")

Region = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``inside(x, y) -> bool array``: the conflict area whose entry and exit mean entering and clearing."""


def make_world(cfg: WorldConfig | None = None) -> "World":
    """The world of ``cfg.layout``: :class:`IntersectionWorld` or :class:`RoundaboutWorld`."""
    cfg = cfg or WorldConfig()
    return {"intersection": IntersectionWorld, "roundabout": RoundaboutWorld}[cfg.layout](cfg)


class World:
    """Geometry and kinematics of two vehicles on fixed paths (any layout).

    Parameters
    ----------
    cfg : :class:`aseq_marl.model.config.WorldConfig`
    paths : ``{"ego": Path, "target": Path}``; they must cross (or merge)
    inside : the conflict area (:data:`Region`): a vehicle has **entered** when
        its front reaches it and **cleared** when its rear has left it for the
        last time (the arc lengths ``s_entry`` / ``s_clear``)
    half_box : half the side of a square around the conflict area (m), for drawing
    """

    layout = "custom"

    def __init__(self, cfg: WorldConfig, paths: dict[str, Path], inside: Region, half_box: float):
        self.cfg = cfg
        self.half_box = half_box
        self.paths = paths
        self.inside = inside
        self.vehicles = {"ego": cfg.ego, "target": cfg.target}
        cx, cy, s_e, s_t = conflict_point(self.paths["ego"], self.paths["target"])
        self.conflict_xy = (cx, cy)
        self.s_conflict = {"ego": s_e, "target": s_t}
        # entered: the front reaches the conflict area; cleared: the rear has left it for the last time
        ends = {a: core.entry_and_clear(self.paths[a], inside, self.vehicles[a].length_m) for a in AGENTS}
        self.s_entry = {a: ends[a][0] for a in AGENTS}
        self.s_clear = {a: ends[a][1] for a in AGENTS}
        self.extent_m = max(p.extent() for p in paths.values())
        """largest ``|x|`` or ``|y|`` any path reaches (m): bounds the observed positions"""
        self.s_end = {a: self.paths[a].length for a in AGENTS}
        self.accelerations = {a: np.array(self.vehicles[a].actions.accelerations) for a in AGENTS}
        self._actions = {a: core.ActionSet.of(self.accelerations[a], cfg.dt_s) for a in AGENTS}
        self._windows: dict[tuple[float, float], dict[str, tuple[float, float]]] = {}
        self.jerk_reach = {a: self.vehicles[a].reach_mps2(cfg.dt_s) for a in AGENTS}
        """largest change of each vehicle's applied acceleration per step (m/s^2; inf: no jerk limit)"""
        self.dt = cfg.dt_s
        self.cap = {a: self.vehicles[a].max_speed_mps for a in AGENTS}
        """each vehicle's speed cap (m/s)"""
        self.halves = (cfg.ego.length_m / 2, cfg.ego.width_m / 2, cfg.target.length_m / 2, cfg.target.width_m / 2)
        """half-length and half-width of the ego's, then the target's footprint (m)"""
        self.touch_reach = sum(math.hypot(v.length_m, v.width_m) / 2 for v in (cfg.ego, cfg.target))
        """the centre distance within which the footprints can touch (the sum of half-diagonals, m)"""
        self.spin = tuple(core.footprint_spin(self.paths[a], self.vehicles[a]) for a in AGENTS)
        """bound on any footprint point's speed over its centre's, per vehicle (:func:`envs.core.footprint_spin`)"""

    # -- states ---------------------------------------------------------------

    def initial_state(self, agent: str, distance_to_conflict_m: float, speed_mps: float,
                      accel_mps2: float = 0.0) -> VehicleState:
        """State of ``agent`` ``distance_to_conflict_m`` before the conflict point.

        Raises ValueError if it does not fit on the approach or exceeds the speed cap.
        """
        s = self.s_conflict[agent] - distance_to_conflict_m
        if s < 0:
            raise ValueError(
                f"{agent}.distance_to_conflict_m = {distance_to_conflict_m} m does not fit on the "
                f"approach road (at most {self.s_conflict[agent]:.1f} m; raise world.approach_length_m)")
        cap = self.vehicles[agent].max_speed_mps
        if speed_mps > cap + 1e-9:
            raise ValueError(f"{agent}.speed_mps = {speed_mps} m/s exceeds the vehicle's cap {cap} m/s")
        return VehicleState(s=s, v=speed_mps, a=accel_mps2)

    def pose(self, agent: str, s: float) -> tuple[float, float, float]:
        """``(x, y, heading)`` of ``agent``'s centre at arc length ``s``."""
        return self.paths[agent].pose(s)

    def kin(self, agent: str, state: VehicleState, a_prev: float | None = None) -> Kin:
        """Kinematics of a (post-decision) state, as the payoff models read it."""
        x, y, _, c, s = self.paths[agent].pose_cs(state.s)
        v = state.v
        return Kin(x, y, v * c, v * s, v, state.a,
                   state.a if a_prev is None else a_prev, self.s_clear[agent] - state.s)

    # -- the actuator (jerk limit) ---------------------------------------------

    def applied(self, agent: str, a_prev, command):
        """The acceleration the actuator applies for ``command`` after ``a_prev`` (m/s^2),
        :func:`envs.core.applied`. Scalars or arrays."""
        return core.applied(a_prev, command, self.jerk_reach[agent])

    def feasible(self, agent: str, a_prev) -> np.ndarray:
        """Which of ``agent``'s actions the actuator can apply after ``a_prev``: a bool array
        ``(n,)`` for a scalar ``a_prev``, ``(k, n)`` for an array (k,); all True without a limit."""
        acc = self.accelerations[agent]
        a_prev = np.asarray(a_prev, dtype=float)
        r = self.jerk_reach[agent]
        if r == math.inf:
            return np.ones(a_prev.shape + acc.shape, dtype=bool)
        return np.abs(acc - a_prev[..., None]) <= r + 1e-6

    def applied_index(self, agent: str, a_prev, index):
        """The action index whose acceleration the actuator applies for action ``index``
        after ``a_prev`` (the action set is closed under the limit: WorldConfig.check)."""
        if self.jerk_reach[agent] == math.inf:
            return index
        acc = self.accelerations[agent]
        a = self.applied(agent, np.asarray(a_prev, dtype=float), acc[np.asarray(index)])
        out = np.abs(acc - np.asarray(a)[..., None]).argmin(axis=-1)
        return int(out) if np.ndim(out) == 0 else out

    # -- dynamics -------------------------------------------------------------

    def advance(self, agent: str, state: VehicleState, accel: float, tau: float | None = None) -> VehicleState:
        """State after holding ``accel`` for ``tau`` (default: one step), eq1–eq4.

        With a jerk-limited actuator the stored acceleration is the one the vehicle goes on
        with (:meth:`settled`): 0 at a standstill after braking or at the cap after accelerating."""
        ds, v = advance(state.v, accel, self.dt if tau is None else tau, self.cap[agent], SCALAR)
        return VehicleState(state.s + ds, v, self.settled(agent, v, accel))

    def settled(self, agent: str, v, accel):
        """The acceleration the actuator goes on from after a step that ended at speed ``v``
        with ``accel`` (:func:`envs.core.settled`). Arrays too."""
        return core.settled(v, accel, self.jerk_reach[agent], self.cap[agent])

    def gap(self, ego_s, target_s, ops=SCALAR):
        """Separating-axis gap of the two footprints at arc lengths ``ego_s``, ``target_s`` (m;
        ``<= 0``: they overlap). Floats, or arrays with ``ops=ARRAY``."""
        if ops is SCALAR:
            pe, pt = self.paths["ego"].pose_cs(ego_s), self.paths["target"].pose_cs(target_s)
            return rectangle_gap(pe[0], pe[1], pe[3], pe[4], pt[0], pt[1], pt[3], pt[4], *self.halves)
        xe, ye, ce, se = self.paths["ego"].poses_cs(ego_s)
        xt, yt, ct, st = self.paths["target"].poses_cs(target_s)
        return rectangle_gap(xe, ye, ce, se, xt, yt, ct, st, *self.halves, ops=ARRAY)

    def swept_collision(self, ego0: VehicleState, tgt0: VehicleState, a_ego: float, a_tgt: float) -> bool:
        """Do the two footprints overlap at any time of the coming interval ``[0, dt]``?

        The world core's swept test (:func:`envs.core.swept_pairs`: conservative advancement,
        or sub-steps with ``world.collision_check = "substeps"``) for one pair of states, each
        vehicle holding its acceleration over the interval, after the quick rejection
        (:func:`envs.core.travel`). No overlap deeper than ``collision_tolerance_m`` is missed."""
        dt = self.dt
        pe = self.paths["ego"].pose_cs(ego0.s)
        pt = self.paths["target"].pose_cs(tgt0.s)
        if math.hypot(pe[0] - pt[0], pe[1] - pt[1]) - core.travel(ego0.v, a_ego, tgt0.v, a_tgt, dt, SCALAR) > self.touch_reach:
            return False
        gap = rectangle_gap(pe[0], pe[1], pe[3], pe[4], pt[0], pt[1], pt[3], pt[4], *self.halves)
        if self.cfg.collision_check == "substeps":
            return bool(self.swept_pairs(np.array([[ego0.s], [tgt0.s]]), np.array([[ego0.v], [tgt0.v]]),
                                         np.array([[a_ego], [a_tgt]]), gap=np.array([gap]))[0])
        bound = (core.speed_bound(ego0.v, a_ego, self.cap["ego"], dt, SCALAR) * self.spin[0]
                 + core.speed_bound(tgt0.v, a_tgt, self.cap["target"], dt, SCALAR) * self.spin[1])
        return core.advance_to_contact(self.gap, ego0.s, ego0.v, a_ego, self.cap["ego"], tgt0.s, tgt0.v, a_tgt,
                                       self.cap["target"], bound, 0.0, gap, dt, self.cfg.collision_tolerance_m)

    def swept_pairs(self, s, v, a, gap=None) -> np.ndarray:
        """:func:`envs.core.swept_pairs` for arrays ``(2, P)`` of ego (row 0) and target (row 1)
        states and accelerations, without the quick rejection (the caller's)."""
        def gap_at(ss, _rows):
            return self.gap(ss[0], ss[1], ARRAY)

        return core.swept_pairs(gap_at, s, v, a, (self.cap["ego"], self.cap["target"]), self.spin, self.dt, self.cfg,
                                gap=gap, scalar_gap_at=lambda _row, p, q: self.gap(p, q))

    def conflict_windows(self, resolution_m: float = 0.05, reach_m: float = 15.0) -> dict[str, tuple[float, float]]:
        """Where along its path each vehicle can touch the other: ``{agent: (before_m, after_m)}``.

        ``agent`` can overlap the other vehicle (wherever that one is on its own
        path) only while its distance to the conflict point lies in
        ``[-after_m, before_m]``. Found once per world on a grid of
        ``resolution_m`` (rounded outwards by one cell) over ``±reach_m`` of the
        conflict point, with the same separating-axis test as the collision check;
        cached per world and arguments.
        """
        key = (resolution_m, reach_m)
        if key not in self._windows:
            d = np.arange(-reach_m, reach_m + resolution_m / 2, resolution_m)
            poses = {}
            for a in AGENTS:
                x, y, h = self.paths[a].poses(np.clip(self.s_conflict[a] - d, 0.0, self.s_end[a]))
                poses[a] = (x, y, np.cos(h), np.sin(h))
            xe, ye, ce, se = (v[:, None] for v in poses["ego"])
            xt, yt, ct, st = (v[None, :] for v in poses["target"])
            touch = rectangle_gap(xe, ye, ce, se, xt, yt, ct, st, *self.halves, ops=ARRAY) <= 0.0
            out = {}
            for a, hit in (("ego", touch.any(axis=1)), ("target", touch.any(axis=0))):
                if not hit.any():
                    out[a] = (0.0, 0.0)
                    continue
                idx = np.nonzero(hit)[0]
                out[a] = (float(d[idx[-1]] + resolution_m), float(-d[idx[0]] + resolution_m))
            self._windows[key] = out
        return dict(self._windows[key])

    def overlap(self, ego: VehicleState, tgt: VehicleState) -> bool:
        """Do the footprints overlap in the given poses?"""
        return self.gap(ego.s, tgt.s) <= 0.0

    # -- look-ahead for the game ----------------------------------------------

    def lookahead(self, agent: str, state: VehicleState, axis: int) -> Kin:
        """Post-decision kinematics of ``agent`` for *each* of its actions
        (:func:`envs.core.lookahead` of one state), shaped to broadcast into the
        ``(n_ego, n_target)`` bimatrix: ``axis=0`` gives ``(n, 1)``, ``axis=1`` gives ``(1, m)``."""
        block = core.post_decision(self.paths[agent], self._actions[agent], self.cap[agent], self.s_clear[agent],
                                   self.dt, state.s, state.v)
        cols = block[:, :, None] if axis == 0 else block[:, None, :]  # one (6, n) block, then views
        acc = self.accelerations[agent]
        return Kin(cols[0], cols[1], cols[2], cols[3], cols[4], acc[:, None] if axis == 0 else acc[None, :],
                   state.a, cols[5])

    def lookahead_states(self, agent: str, s, v, a_prev, axis: int) -> Kin:
        """:func:`envs.core.lookahead` of ``agent`` for k states ``(s, v, a_prev)`` (arrays (k,)),
        shaped ``(k, n, 1)`` (``axis=0``) or ``(k, 1, m)`` (``axis=1``)."""
        return core.lookahead(self.paths[agent], self._actions[agent], self.cap[agent], self.s_clear[agent],
                              self.dt, s, v, a_prev, axis)


class IntersectionWorld(World):
    """The paper's four-way intersection (module docstring: the layout): the routes
    ``S:straight`` (the ego) and ``N:left`` (the target) of :mod:`envs.routes`.

    Parameters
    ----------
    cfg : :class:`aseq_marl.model.config.WorldConfig` (its ``layout`` is not read:
        this class is the intersection; :func:`make_world` dispatches on it)
    """

    layout = "intersection"

    def __init__(self, cfg: WorldConfig | None = None):
        cfg = cfg or WorldConfig()
        j = Junction(cfg.replace(layout="intersection") if cfg.layout != "intersection" else cfg)
        super().__init__(cfg, {"ego": j.path("S:straight"), "target": j.path("N:left")}, j.inside, half_box=j.half_box)


class RoundaboutWorld(World):
    """A single-lane roundabout with four arms (the paper's §IV generalization test).

    Layout (right-hand traffic, counter-clockwise circulation, centre at the
    origin, arms north, east, south and west, one lane of width ``w`` per
    direction on each arm as at the intersection; the routes of :mod:`envs.routes`):

    * the **ring**: its lane's centre line is a circle of radius
      ``R = world.ring_radius_m`` (13 m by default: a compact single-lane urban
      roundabout, inscribed diameter ~30 m; its central island has radius
      ``R - w/2`` = 11.25 m);
    * an **entry** turns right from the arm's incoming lane (``x = +w/2`` for the
      south arm) onto the ring along a circular curve of radius
      ``r = world.ring_entry_radius_m`` (12 m) tangent to both the lane and the
      ring (its centre is ``R + r`` from the origin), so a vehicle joins the ring
      tangentially; an **exit** is the mirror image, onto the arm's outgoing lane;
    * the **ego** (``S:straight``) enters from the south and leaves at the opposite (north)
      exit, driving the east side of the ring ("crossing" the roundabout);
    * the **target** (``N:left``) enters from the north, circulates through the west and
      south side, passes the ego's entry and leaves at the east exit.

    The **conflict point** is where the ego's entry curve meets the ring, the
    point where the circulating target passes the ego's entry: the paths merge
    there tangentially and share the ring up to the east exit (a merge
    conflict, the conflict of a single-lane roundabout), so a vehicle that goes
    second follows the first until the target leaves. It is computed by
    :func:`envs.geometry.conflict_point` like the intersection's.

    The **box** (the conflict area) is the disc of the ring's outer edge,
    radius ``R + w/2``: a vehicle has **entered** the roundabout when its front
    reaches the outer edge of the ring, and has **cleared** it when its rear has
    left that disc on its exit curve. Payoff terms that read "the remaining
    distance through the intersection" read the distance until cleared; the
    distance to the "intersection centre" (eq7) is to the ring's centre.

    The vehicle model is unchanged: speed along the path only (no lateral
    dynamics, so no curve-speed limit; a 12 m/s ride around R = 13 m would mean
    ~11 m/s² of lateral acceleration, which the model does not represent).
    """

    layout = "roundabout"

    def __init__(self, cfg: WorldConfig | None = None):
        cfg = cfg or WorldConfig(layout="roundabout")
        j = Junction(cfg.replace(layout="roundabout") if cfg.layout != "roundabout" else cfg)
        self.ring_radius_m = cfg.ring_radius_m
        super().__init__(cfg, {"ego": j.path("S:straight"), "target": j.path("N:left")}, j.inside, half_box=j.half_box)
