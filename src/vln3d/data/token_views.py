"""F_sem's 16 cells as the 36 views a VLN image-feature reader indexes (DUET, HAMT, EnvDrop).

F_sem is a bird's-eye 4 x 4 grid over the viewpoint's voxel grid (world-aligned, centred on the
viewpoint, +-``extent_m``): token t is cell (t // 4, t % 4), its centre at x = -extent + (ix +
0.5) * cell, y likewise. A reader of image features expects 36 rows in Matterport3DSimulator's
order: view ix looks at heading (ix % 12) * 30 deg (clockwise from world +y, the simulator's
heading) and elevation (ix // 12 - 1) * 30 deg.

View ix's feature is the mean of the cells whose centre, seen from the viewpoint, lies inside
that view's horizontal field of view (the simulator's 640 x 480 views with a 60 deg vertical
field: 75.2 deg across, so each view sees 2 or 3 of the 16 cells, and each cell is seen from 2
headings, as neighbouring camera views overlap). F_sem has no elevation axis (the encoder pools
height), so a heading's three elevations share one feature: say so to a reader that tells
elevations apart. ``pooled`` is the mean of all 16 (one 3D token per viewpoint).
"""

from __future__ import annotations

import math

import numpy as np

VIEWS = 36
HEADINGS = 12
IMAGE_W, IMAGE_H, VFOV_DEG = 640, 480, 60.0  # the R2R views (Matterport3DSimulator's defaults)
HFOV_DEG = math.degrees(2 * math.atan(math.tan(math.radians(VFOV_DEG) / 2) * IMAGE_W / IMAGE_H))


def cell_headings(tokens: int, extent_m: float) -> np.ndarray:
    """(tokens,) heading of each cell centre from the viewpoint, degrees in [0, 360), clockwise
    from world +y; cells are row-major (x, then y)."""
    n = math.isqrt(tokens)
    if n * n != tokens:
        raise ValueError(f"{tokens} tokens do not form a square grid")
    centres = -extent_m + (2 * extent_m / n) * (np.arange(n) + 0.5)
    dx, dy = np.repeat(centres, n), np.tile(centres, n)
    return np.degrees(np.arctan2(dx, dy)) % 360.0


def view_weights(tokens: int = 16, extent_m: float = 8.0, hfov_deg: float = HFOV_DEG) -> np.ndarray:
    """(36, tokens) float32: row ix averages the cells inside view ix's horizontal field of view."""
    cells = cell_headings(tokens, extent_m)
    w = np.zeros((VIEWS, tokens), np.float64)
    for ix in range(VIEWS):
        heading = (ix % HEADINGS) * 360.0 / HEADINGS
        off = (cells - heading + 180.0) % 360.0 - 180.0
        seen = np.abs(off) <= hfov_deg / 2
        w[ix, seen] = 1.0 / seen.sum()
    return w.astype(np.float32)


def as_views(tokens: np.ndarray, extent_m: float = 8.0) -> np.ndarray:
    """(tokens, C) F_sem -> (36, C) views, in the tokens' dtype (accumulated in float32)."""
    w = view_weights(tokens.shape[0], extent_m)
    return (w @ np.asarray(tokens, np.float32)).astype(tokens.dtype)


def pooled(tokens: np.ndarray) -> np.ndarray:
    """(tokens, C) -> (1, C): the mean of all cells."""
    return np.asarray(tokens, np.float32).mean(axis=0, keepdims=True).astype(tokens.dtype)
