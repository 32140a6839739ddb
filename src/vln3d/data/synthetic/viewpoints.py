"""Viewpoints about 2 m apart at camera height, and the navigation graph between them.

``visible``: nothing blocks the straight line between the two cameras (within 10 m).
``unobstructed``: visible, at most 3.5 m apart, and the line is also clear at 0.3 m and 1.0 m
above the floor (no furniture in the way). Viewpoints outside the largest connected component
are written with ``included: false``, as in the real graphs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vln3d.data.geometry import norm3
from vln3d.data.synthetic.layout import FloorPlan
from vln3d.data.synthetic.render import Renderer

MAX_VISIBLE_M = 10.0
MAX_STEP_M = 3.5


@dataclass(frozen=True)
class Placed:
    """Viewpoints: camera positions (n, 3) world metres, floor heights, rooms (-1: doorway)."""

    positions: np.ndarray
    rooms: np.ndarray
    visible: np.ndarray
    unobstructed: np.ndarray
    included: np.ndarray


def candidate_points(plan: FloorPlan, footprints: list[tuple], rng: np.random.Generator,
                     spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Doorway centres first, then free floor points at least ``spacing`` apart."""
    pts = [(d.x, d.y) for d in plan.doors]
    rooms = [-1] * len(pts)
    grid = []
    for room in plan.rooms:
        xs = np.arange(room.x0 + 0.5, room.x1 - 0.5 + 1e-9, 0.25)
        ys = np.arange(room.y0 + 0.5, room.y1 - 0.5 + 1e-9, 0.25)
        for x in xs:
            for y in ys:
                if all(not (f[0] - 0.4 < x < f[2] + 0.4 and f[1] - 0.4 < y < f[3] + 0.4) for f in footprints):
                    grid.append((x, y, room.index))
    for i in rng.permutation(len(grid)):
        x, y, r = grid[i]
        if all((x - px) * (x - px) + (y - py) * (y - py) >= spacing * spacing for px, py in pts):
            pts.append((x, y))
            rooms.append(r)
    return np.array(pts, dtype=np.float64), np.array(rooms, dtype=np.int64)


def _clear(renderer: Renderer, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For pairs of points, True where the segment a->b hits nothing."""
    d = b - a
    dist = norm3(d)
    t, _ = renderer.cast(a, d / dist[:, None])
    return t >= dist - 1e-3


def connect(plan: FloorPlan, xy: np.ndarray, rooms: np.ndarray, camera_z: np.ndarray,
            renderer: Renderer) -> Placed:
    n = len(xy)
    pos = np.column_stack([xy, camera_z])
    i, j = np.triu_indices(n, 1)
    dx, dy = xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1]
    dxy = np.sqrt(dx * dx + dy * dy)
    near = dxy <= MAX_VISIBLE_M
    i, j, dxy = i[near], j[near], dxy[near]
    vis = _clear(renderer, pos[i], pos[j])
    step = vis & (dxy <= MAX_STEP_M)
    for h in (0.3, 1.0):
        lo_i = np.column_stack([xy[i], np.full(len(i), h)])
        lo_j = np.column_stack([xy[j], np.full(len(j), h)])
        step &= _clear(renderer, lo_i, lo_j)
    visible = np.zeros((n, n), dtype=bool)
    unob = np.zeros((n, n), dtype=bool)
    visible[i, j] = visible[j, i] = vis
    unob[i, j] = unob[j, i] = step
    included = _largest_component(unob)
    return Placed(pos, rooms, visible, unob, included)


def _largest_component(adj: np.ndarray) -> np.ndarray:
    n = len(adj)
    label = -np.ones(n, dtype=np.int64)
    for s in range(n):
        if label[s] >= 0:
            continue
        stack, label[s] = [s], s
        while stack:
            u = stack.pop()
            for v in np.flatnonzero(adj[u]):
                if label[v] < 0:
                    label[v] = s
                    stack.append(v)
    best = np.bincount(label).argmax()
    return label == best
