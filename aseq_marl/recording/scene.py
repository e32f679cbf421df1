"""What a recording draws and where: timeline names, colours and limits, and the map geometry
(road lines, the conflict zone, vehicle outlines) in screen coordinates."""

from __future__ import annotations

import math

import numpy as np

from envs.geometry import Arc, Line, conflict_point
from envs.geometry import Path as RoutePath

STEP = "step"
"""sequence timeline: 0 = initial state, k = after the k-th env step"""
SIM_TIME = "sim_time"
"""duration timeline: simulated time of the state (s)"""

TRAIL_STEPS = 30
"""default trail length (states; 3 s at dt = 0.1 s)"""
HEADING_LOOKAHEAD_S = 0.5
"""the heading arrow reaches this far ahead of the front bumper at the current speed (s)"""
TTC_PLOT_CAP_S = 10.0
"""default cap of the TTC plot (s): an infinite TTC (vehicles not closing in) is drawn at the cap"""
BELIEF_THRESHOLD = 0.5
"""P(malicious) crossing this value is a text event"""
STOP_SPEED_MPS = 0.05
"""a vehicle slower than this has stopped (m/s)"""
MAP_VIEW_MAX_M = 30.0
"""half-width of the map view (m), around the conflict point: the intersection and the vehicles
near the conflict at a readable size (a 4.5 m car is ~7 % of the view); vehicles further out
enter the frame as they approach"""
BELIEF_LINE_WIDTHS = (3.0, 1.5)
"""line widths (px) in the belief panel: P(malicious), and each ToM order's belief"""
TABLE_MAX_CELLS = 400
"""the markdown bimatrix table in ``game/<a>/summary`` is written up to this many cells"""

COLORS = {
    "ego": (40, 110, 230),
    "target": (225, 50, 50),
    "road": (190, 190, 190),
    "marking": (230, 220, 120),
    "box": (140, 140, 150),
    "conflict": (255, 160, 0),
    "collision": (255, 230, 0),
    "grid": (120, 120, 120),
    "equilibrium": (60, 180, 75),
    "nearest": (255, 160, 0),
    "played": (200, 60, 200),
}
"""RGB colours; the vehicles match :mod:`envs.render`"""

SERIES_COLORS = {
    "W_s": (230, 80, 60), "W_e": (60, 160, 230), "W_c": (90, 190, 90),
    "f_s": (230, 80, 60), "f_e": (60, 160, 230), "f_c": (90, 190, 90),
    "R_ToM": (170, 90, 220), "R_Game": (60, 170, 170), "R": (240, 240, 240),
    "p_malicious": (255, 150, 30),  # saturated orange: visible on the dark and the light theme
}


def faded(color: tuple) -> tuple:
    """A paler ``color`` (halfway to light grey): the target's series where both vehicles share a plot."""
    return tuple((int(c) + 200) // 2 for c in color)


# diagnostics with a dedicated entity; any other scalar goes to plots/extras
KNOWN_EXTRAS = {"q_values", "p_malicious", "beliefs", "R_ToM", "R_Game", "R", "game_distance",
                 "payoff_ego", "payoff_target", "equilibria", "nearest", "played", "decision"}
LEVELS = ("CRITICAL", "ERROR", "WARN", "INFO", "DEBUG", "TRACE")


def screen(xy: np.ndarray) -> np.ndarray:
    """World (or acceleration-space) points ``(..., 2)`` as logged to a 2D view: y negated."""
    out = np.array(xy, dtype=float, copy=True)
    out[..., 1] *= -1.0
    return out


def map_view_range(world, half_m: float = MAP_VIEW_MAX_M) -> tuple[list[float], list[float]]:
    """``(x_range, y_range)`` of the map view in screen coordinates (:func:`screen`):
    ``half_m`` either side of the conflict point (m). A 2D view's ``VisualBounds2D``
    in the blueprint takes these."""
    cx, cy = screen(np.asarray(world.conflict_xy, dtype=float))
    return [float(cx - half_m), float(cx + half_m)], [float(cy - half_m), float(cy + half_m)]


def outlines(x, y, heading, length: float, width: float) -> np.ndarray:
    """Closed outlines ``(N, 5, 2)`` of oriented rectangles (the corners of
    :func:`envs.geometry.rectangle_corners`, counter-clockwise, first repeated)."""
    x, y, h = (np.asarray(v, dtype=float).reshape(-1) for v in (x, y, heading))
    c, s = np.cos(h)[:, None], np.sin(h)[:, None]
    hl, hw = length / 2, width / 2
    u = np.array([hl, -hl, -hl, hl, hl])
    v = np.array([hw, hw, -hw, -hw, hw])
    return np.stack([x[:, None] + c * u - s * v, y[:, None] + s * u + c * v], axis=-1)


def _offset_path(path: RoutePath, d: float) -> RoutePath:
    """The path shifted ``d`` metres to its left (lines parallel, arcs concentric)."""
    segs = []
    for seg in path.segments:
        if isinstance(seg, Line):
            h = seg.heading
            nx, ny = -math.sin(h) * d, math.cos(h) * d
            segs.append(Line((seg.start[0] + nx, seg.start[1] + ny), (seg.end[0] + nx, seg.end[1] + ny)))
        else:
            turn = 1.0 if seg.sweep > 0 else -1.0
            segs.append(Arc(seg.center, seg.radius - turn * d, seg.theta0, seg.sweep))
    return RoutePath(segs)


def conflict_zone(world) -> np.ndarray:
    """Closed outline ``(5, 2)`` of the conflict zone: where the corridors swept
    by the two bodies (each path widened by its vehicle's width) overlap.

    Its corners are the crossings of the corridors' edges; falls back to a
    square around the conflict point if an edge pair does not cross.
    """
    we, wt = world.vehicles["ego"].width_m, world.vehicles["target"].width_m
    corners = []
    try:
        for de in (-we / 2, we / 2):
            for dt in (-wt / 2, wt / 2):
                x, y, _, _ = conflict_point(_offset_path(world.paths["ego"], de),
                                            _offset_path(world.paths["target"], dt))
                corners.append((x, y))
    except ValueError:
        cx, cy = world.conflict_xy
        r = max(we, wt) / 2
        corners = [(cx - r, cy - r), (cx + r, cy - r), (cx + r, cy + r), (cx - r, cy + r)]
    pts = np.array(corners)
    centre = pts.mean(axis=0)
    order = np.argsort(np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0]))
    pts = pts[order]
    return np.vstack([pts, pts[:1]])


def road_lines(world) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """``(edges, centre_lines, box)`` of the four-arm road as polylines (world m).

    Each arm reaches as far as the paths do beyond the box, at least
    ``exit_length_m`` (the arm no vehicle uses is drawn that long).
    """
    w = world.half_box
    pts = np.vstack([p.points(50) for p in world.paths.values()])
    floor = world.cfg.exit_length_m
    reach = {"north": max(pts[:, 1].max() - w, floor), "south": max(-pts[:, 1].min() - w, floor),
             "east": max(pts[:, 0].max() - w, floor), "west": max(-pts[:, 0].min() - w, floor)}
    n, s, e, wst = w + reach["north"], -w - reach["south"], w + reach["east"], -w - reach["west"]
    edges = [np.array([(-w, w), (-w, n)]), np.array([(w, w), (w, n)]),
             np.array([(-w, -w), (-w, s)]), np.array([(w, -w), (w, s)]),
             np.array([(w, w), (e, w)]), np.array([(w, -w), (e, -w)]),
             np.array([(-w, w), (wst, w)]), np.array([(-w, -w), (wst, -w)])]
    centre = [np.array([(0.0, w), (0.0, n)]), np.array([(0.0, -w), (0.0, s)]),
              np.array([(w, 0.0), (e, 0.0)]), np.array([(-w, 0.0), (wst, 0.0)])]
    box = np.array([(-w, -w), (w, -w), (w, w), (-w, w), (-w, -w)])
    return edges, centre, box
