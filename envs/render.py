"""Top-down rgb_array rendering with numpy only (no display, no matplotlib).

Draws the roads, the intersection box, both paths, the conflict point and
both vehicles as filled oriented rectangles (ego blue, target red).
"""

from __future__ import annotations

import numpy as np

from envs.geometry import rectangle_corners

SIZE_PX = 400
"""image side (pixels)"""
VIEW_M = 40.0
"""half-width of the square view around the centre (m)"""

_GRASS = (92, 140, 80)
_ROAD = (70, 70, 74)
_BOX = (90, 90, 96)
_PATH = (210, 210, 120)
_EGO = (40, 110, 230)
_TARGET = (225, 50, 50)
_CONFLICT = (255, 160, 0)


def _to_px(x, y):
    scale = SIZE_PX / (2 * VIEW_M)
    return (np.asarray(x) + VIEW_M) * scale, (VIEW_M - np.asarray(y)) * scale


def _fill_convex(img, corners, color):
    px, py = _to_px(corners[:, 0], corners[:, 1])
    x0, x1 = int(max(np.floor(px.min()), 0)), int(min(np.ceil(px.max()), SIZE_PX - 1))
    y0, y1 = int(max(np.floor(py.min()), 0)), int(min(np.ceil(py.max()), SIZE_PX - 1))
    if x0 > x1 or y0 > y1:
        return
    gx, gy = np.meshgrid(np.arange(x0, x1 + 1) + 0.5, np.arange(y0, y1 + 1) + 0.5)
    inside = np.ones_like(gx, dtype=bool)
    n = len(px)
    # pixel y points down, which flips the winding: test against the sign of the area
    area = sum(px[i] * py[(i + 1) % n] - px[(i + 1) % n] * py[i] for i in range(n))
    sign = 1.0 if area > 0 else -1.0
    for i in range(n):
        ax, ay, bx, by = px[i], py[i], px[(i + 1) % n], py[(i + 1) % n]
        inside &= sign * ((bx - ax) * (gy - ay) - (by - ay) * (gx - ax)) >= 0
    img[y0:y1 + 1, x0:x1 + 1][inside] = color


def _rect(img, xmin, xmax, ymin, ymax, color):
    corners = np.array([(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)])
    _fill_convex(img, corners, color)


def render_frame(world, state, alive) -> np.ndarray:
    """``(SIZE_PX, SIZE_PX, 3)`` uint8 image of the world in ``state``."""
    img = np.empty((SIZE_PX, SIZE_PX, 3), dtype=np.uint8)
    img[:] = _GRASS
    h = world.half_box
    ring = getattr(world, "ring_radius_m", None)
    if ring is None:
        _rect(img, -h, h, -VIEW_M, VIEW_M, _ROAD)
        _rect(img, -VIEW_M, VIEW_M, -h, h, _ROAD)
        _rect(img, -h, h, -h, h, _BOX)
    else:  # the roundabout: its arms, the ring (the conflict area) and the central island
        w = world.cfg.lane_width_m
        _rect(img, -w, w, -VIEW_M, VIEW_M, _ROAD)
        _rect(img, -VIEW_M, VIEW_M, -w, w, _ROAD)
        g = (np.arange(SIZE_PX) + 0.5) * (2 * VIEW_M / SIZE_PX) - VIEW_M
        gx, gy = np.meshgrid(g, -g)
        r = np.hypot(gx, gy)
        img[r <= h] = _BOX
        img[r < ring - w / 2] = _GRASS
    for path in world.paths.values():
        px, py = _to_px(*path.points(800).T)
        ok = (px >= 0) & (px < SIZE_PX) & (py >= 0) & (py < SIZE_PX)
        img[py[ok].astype(int), px[ok].astype(int)] = _PATH
    cx, cy = world.conflict_xy
    _rect(img, cx - 0.4, cx + 0.4, cy - 0.4, cy + 0.4, _CONFLICT)
    for agent, color in (("target", _TARGET), ("ego", _EGO)):
        if agent not in state or not alive.get(agent, True):
            continue
        x, y, heading = world.pose(agent, state[agent].s)
        v = world.vehicles[agent]
        _fill_convex(img, rectangle_corners(x, y, heading, v.length_m, v.width_m), color)
    return img
