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
from envs.geometry import Arc, Line, Path, conflict_point, rectangle_gap, square_region
from envs.kinematics import VehicleState, advance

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
        # a vehicle has cleared the conflict area once its rear is out of it
        self.s_clear = {a: self.paths[a].project_region_exit(inside) + self.vehicles[a].length_m / 2
                        for a in AGENTS}
        self.s_entry = {a: self.paths[a].project_region_entry(inside) - self.vehicles[a].length_m / 2
                        for a in AGENTS}
        self.extent_m = max(p.extent() for p in paths.values())
        """largest ``|x|`` or ``|y|`` any path reaches (m): bounds the observed positions"""
        self.s_end = {a: self.paths[a].length for a in AGENTS}
        self.accelerations = {a: np.array(self.vehicles[a].actions.accelerations) for a in AGENTS}
        self._windows: dict[tuple[float, float], dict[str, tuple[float, float]]] = {}
        self._a_range = {a: (float(self.accelerations[a].min()), float(self.accelerations[a].max())) for a in AGENTS}
        self.jerk_reach = {a: self.vehicles[a].reach_mps2(cfg.dt_s) for a in AGENTS}
        """largest change of each vehicle's applied acceleration per step (m/s^2; inf: no jerk limit)"""
        self._a_dt = {a: self.accelerations[a] * cfg.dt_s for a in AGENTS}
        self._half_a_dt2 = {a: 0.5 * self.accelerations[a] * cfg.dt_s ** 2 for a in AGENTS}
        self._sizes = ((cfg.ego.length_m, cfg.target.length_m), (cfg.ego.width_m, cfg.target.width_m))
        half_diag = [math.hypot(v.length_m, v.width_m) / 2 for v in (cfg.ego, cfg.target)]
        self._reach = sum(half_diag)
        # per-step constants of the hot path (env.step, swept_collision)
        self._dt = cfg.dt_s
        self._cap = {a: self.vehicles[a].max_speed_mps for a in AGENTS}
        self._halves = (cfg.ego.length_m / 2, cfg.ego.width_m / 2, cfg.target.length_m / 2, cfg.target.width_m / 2)
        # no point of a footprint moves faster than (1 + half-diagonal * max curvature) x its
        # centre's speed (the footprint turns with the path's tangent); bounds the swept test
        self._spin = tuple(1.0 + hd * max((1.0 / seg.radius for seg in self.paths[a].segments
                                           if isinstance(seg, Arc)), default=0.0)
                           for a, hd in zip(AGENTS, half_diag))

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
        """The acceleration the actuator applies for ``command`` after ``a_prev`` (m/s^2):
        ``clip(command, a_prev - J dt, a_prev + J dt)`` with ``J = jerk_limit_mps3``
        (the command itself without a limit). Scalars or arrays."""
        r = self.jerk_reach[agent]
        if r == math.inf:
            return command
        if isinstance(command, np.ndarray) or isinstance(a_prev, np.ndarray):
            return np.clip(command, np.asarray(a_prev) - r, np.asarray(a_prev) + r)
        return min(max(command, a_prev - r), a_prev + r)  # the env's per-step scalar path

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
        ds, v = advance(state.v, accel, self._dt if tau is None else tau, self._cap[agent], SCALAR)
        return VehicleState(state.s + ds, v, self.settled(agent, v, accel))

    def settled(self, agent: str, v, accel):
        """The acceleration a jerk-limited actuator ramps on from after a step that ended at speed
        ``v`` with ``accel``: 0 when braking has stopped the vehicle or accelerating has brought it
        to its cap (its brakes hold it still; its speed is held), else ``accel``. Without a limit
        the command itself (the paper's model, where the next step may jump anywhere). Arrays too."""
        if self.jerk_reach[agent] == math.inf:
            return accel
        cap = self._cap[agent]
        if isinstance(v, np.ndarray) or isinstance(accel, np.ndarray):
            return np.where(((v <= 0.0) & (accel < 0.0)) | ((v >= cap) & (accel > 0.0)), 0.0, accel)
        return 0.0 if (v <= 0.0 and accel < 0.0) or (v >= cap and accel > 0.0) else accel

    def swept_collision(self, ego0: VehicleState, tgt0: VehicleState, a_ego: float, a_tgt: float) -> bool:
        """Do the two footprints overlap at any time of the coming interval ``[0, dt]``?

        Each vehicle holds its acceleration over the interval (exact motion of
        :func:`envs.kinematics.advance`). The interval is skipped at once when
        the centres cannot come within touching distance (centre distance
        minus the distance both can travel exceeds the sum of
        half-diagonals). Otherwise, with ``world.collision_check``:

        * ``"swept"`` (default) — conservative advancement: the separating-axis
          gap ``g`` is a lower bound on the distance between the footprints,
          and no point of either footprint moves faster than a known bound
          ``V``, so no contact can happen within ``g / V``; the test jumps
          ahead by ``max(g, collision_tolerance_m) / V`` until the footprints
          overlap or the interval ends. No overlap deeper than
          ``collision_tolerance_m`` is missed, however fast the vehicles move.
        * ``"substeps"`` — only the poses at ``collision_substeps`` evenly
          spaced times in ``(0, dt]`` are checked; a graze between them
          (a corner clipping through) is missed.
        """
        dt = self._dt
        pe = self.paths["ego"].pose_cs(ego0.s)
        pt = self.paths["target"].pose_cs(tgt0.s)
        reach = ego0.v * dt + 0.5 * max(a_ego, 0.0) * dt * dt + tgt0.v * dt + 0.5 * max(a_tgt, 0.0) * dt * dt
        if math.hypot(pe[0] - pt[0], pe[1] - pt[1]) - reach > self._reach:
            return False
        if self.cfg.collision_check == "substeps":
            return self._substep_collision(ego0, tgt0, a_ego, a_tgt)
        return self._swept_collision(ego0, tgt0, a_ego, a_tgt, pe, pt)

    def _gap(self, pe, pt) -> float:
        hla, hwa, hlb, hwb = self._halves
        return rectangle_gap(pe[0], pe[1], pe[3], pe[4], pt[0], pt[1], pt[3], pt[4], hla, hwa, hlb, hwb)

    def _substep_collision(self, ego0: VehicleState, tgt0: VehicleState, a_ego: float, a_tgt: float) -> bool:
        dt, n = self._dt, self.cfg.collision_substeps
        path_e, path_t = self.paths["ego"], self.paths["target"]
        cap_e, cap_t = self._cap["ego"], self._cap["target"]
        for k in range(1, n + 1):
            tau = dt * k / n
            ds_e, _ = advance(ego0.v, a_ego, tau, cap_e, SCALAR)
            ds_t, _ = advance(tgt0.v, a_tgt, tau, cap_t, SCALAR)
            if self._gap(path_e.pose_cs(ego0.s + ds_e), path_t.pose_cs(tgt0.s + ds_t)) <= 0.0:
                return True
        return False

    def _swept_collision(self, ego0: VehicleState, tgt0: VehicleState, a_ego: float, a_tgt: float,
                         pe, pt) -> bool:
        dt = self._dt
        cap_e, cap_t = self._cap["ego"], self._cap["target"]
        # speed is monotone within the interval, so its bound is the larger end value
        v_e = max(ego0.v, min(max(ego0.v + a_ego * dt, 0.0), cap_e))
        v_t = max(tgt0.v, min(max(tgt0.v + a_tgt * dt, 0.0), cap_t))
        bound = v_e * self._spin[0] + v_t * self._spin[1]
        return self._advance_to_contact(ego0.s, ego0.v, a_ego, tgt0.s, tgt0.v, a_tgt, bound, 0.0,
                                        self._gap(pe, pt))

    def _advance_to_contact(self, se: float, ve: float, a_ego: float, st: float, vt: float, a_tgt: float,
                            bound: float, tau: float, gap: float) -> bool:
        """The conservative advancement of :meth:`swept_collision` from time ``tau`` of the
        interval, where the gap is ``gap`` (``bound``: the speed bound of any footprint
        point, m/s). :func:`envs.batch.swept_collision` finishes its last few elements
        here, one at a time, from where its array loop left them."""
        dt = self._dt
        cap_e, cap_t = self._cap["ego"], self._cap["target"]
        tol = self.cfg.collision_tolerance_m
        path_e, path_t = self.paths["ego"], self.paths["target"]
        while gap > 0.0:
            if gap > bound * (dt - tau):
                return False  # no contact possible before the interval ends
            tau = min(tau + max(gap, tol) / bound, dt)
            ds_e, _ = advance(ve, a_ego, tau, cap_e, SCALAR)
            ds_t, _ = advance(vt, a_tgt, tau, cap_t, SCALAR)
            gap = self._gap(path_e.pose_cs(se + ds_e), path_t.pose_cs(st + ds_t))
        return True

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
            touch = rectangle_gap(xe, ye, ce, se, xt, yt, ct, st, *self._halves, ops=ARRAY) <= 0.0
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
        return self._gap(self.paths["ego"].pose_cs(ego.s), self.paths["target"].pose_cs(tgt.s)) <= 0.0

    # -- look-ahead for the game ----------------------------------------------

    def lookahead(self, agent: str, state: VehicleState, axis: int) -> Kin:
        """Post-decision kinematics of ``agent`` for *each* of its actions.

        The arrays are shaped to broadcast into the ``(n_ego, n_target)``
        bimatrix: ``axis=0`` gives ``(n, 1)``, ``axis=1`` gives ``(1, m)``.
        """
        acc = self.accelerations[agent]
        dt, cap = self._dt, self._cap[agent]
        lo, hi = self._a_range[agent]
        if state.v + lo * dt >= 0.0 and state.v + hi * dt <= cap:
            # no action reaches a stop or the cap within the step: plain constant acceleration
            ds = state.v * dt + self._half_a_dt2[agent]
            v = state.v + self._a_dt[agent]
        else:
            ds, v = advance(state.v, acc, dt, cap, ARRAY)
        s = state.s + ds
        x, y, h = self.paths[agent].poses(s)
        # one (6, n) block, then views: cheaper than six reshapes
        block = np.stack((x, y, v * np.cos(h), v * np.sin(h), v, self.s_clear[agent] - s))
        cols = block[:, :, None] if axis == 0 else block[:, None, :]
        a = acc[:, None] if axis == 0 else acc[None, :]
        return Kin(cols[0], cols[1], cols[2], cols[3], cols[4], a, state.a, cols[5])


def _disc(radius: float) -> Region:
    """The disc ``hypot(x, y) <= radius`` around the origin."""
    def inside(x, y):
        return np.hypot(x, y) <= radius + 1e-9
    return inside


class IntersectionWorld(World):
    """The paper's four-way intersection (module docstring: the layout).

    Parameters
    ----------
    cfg : :class:`aseq_marl.model.config.WorldConfig` (its ``layout`` is not read:
        this class is the intersection; :func:`make_world` dispatches on it)
    """

    layout = "intersection"

    def __init__(self, cfg: WorldConfig | None = None):
        cfg = cfg or WorldConfig()
        w = cfg.lane_width_m
        paths = {
            "ego": Path([Line((w / 2, -w - cfg.approach_length_m), (w / 2, w + cfg.exit_length_m))]),
            "target": Path([
                Line((-w / 2, w + cfg.approach_length_m), (-w / 2, w)),
                Arc(center=(w, w), radius=1.5 * w, theta0=math.pi, sweep=math.pi / 2),
                Line((w, -w / 2), (w + cfg.exit_length_m, -w / 2)),
            ]),
        }
        super().__init__(cfg, paths, square_region(w), half_box=w)


def _rotate(p: tuple[float, float], beta: float) -> tuple[float, float]:
    c, s = math.cos(beta), math.sin(beta)
    return (c * p[0] - s * p[1], s * p[0] + c * p[1])


def _rotated(seg, beta: float):
    if isinstance(seg, Line):
        return Line(_rotate(seg.start, beta), _rotate(seg.end, beta))
    return Arc(center=_rotate(seg.center, beta), radius=seg.radius, theta0=seg.theta0 + beta, sweep=seg.sweep)


class RoundaboutWorld(World):
    """A single-lane roundabout with four arms (the paper's §IV generalization test).

    Layout (right-hand traffic, counter-clockwise circulation, centre at the
    origin, arms north, east, south and west, one lane of width ``w`` per
    direction on each arm as at the intersection):

    * the **ring**: its lane's centre line is a circle of radius
      ``R = world.ring_radius_m`` (13 m by default: a compact single-lane urban
      roundabout, inscribed diameter ~30 m; its central island has radius
      ``R - w/2`` = 11.25 m);
    * an **entry** turns right from the arm's incoming lane (``x = +w/2`` for the
      south arm) onto the ring along a circular curve of radius
      ``r = world.ring_entry_radius_m`` (12 m) tangent to both the lane and the
      ring (its centre is ``R + r`` from the origin), so a vehicle joins the ring
      tangentially; an **exit** is the mirror image, onto the arm's outgoing lane;
    * the **ego** enters from the south and leaves at the opposite (north) exit,
      driving the east side of the ring ("crossing" the roundabout);
    * the **target** enters from the north, circulates through the west and south
      side, passes the ego's entry and leaves at the east exit.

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
        w, R, r = cfg.lane_width_m, cfg.ring_radius_m, cfg.ring_entry_radius_m
        # the south arm's entry curve: centre (w/2 + r, y_c) with |centre| = R + r (tangent to the ring)
        cx = w / 2 + r
        y_c = -math.sqrt((R + r) ** 2 - cx ** 2)
        phi = math.atan2(y_c, cx)  # polar angle (on the ring) where the entry curve joins it; < 0
        entry = [Line((w / 2, y_c - cfg.approach_length_m), (w / 2, y_c)),
                 Arc(center=(cx, y_c), radius=r, theta0=math.pi, sweep=phi)]
        exit_ = [Arc(center=(-cx, y_c), radius=r, theta0=-phi, sweep=phi),
                 Line((-w / 2, y_c), (-w / 2, y_c - cfg.exit_length_m))]
        # arm angles (radians of rotation from the south arm): south 0, east pi/2, north pi, west 3pi/2
        arms = {"south": 0.0, "east": math.pi / 2, "north": math.pi, "west": 3 * math.pi / 2}

        def route(arm_in: str, arm_out: str) -> Path:
            b_in, b_out = arms[arm_in], arms[arm_out]
            theta_in = phi + b_in  # where the entry joins the ring
            theta_out = math.pi - phi + b_out  # where the exit leaves it
            sweep = (theta_out - theta_in) % (2 * math.pi)
            return Path([_rotated(s, b_in) for s in entry]
                        + [Arc(center=(0.0, 0.0), radius=R, theta0=theta_in, sweep=sweep)]
                        + [_rotated(s, b_out) for s in exit_])

        paths = {"ego": route("south", "north"), "target": route("north", "east")}
        self.ring_radius_m = R
        super().__init__(cfg, paths, _disc(R + w / 2), half_box=R + w / 2)
