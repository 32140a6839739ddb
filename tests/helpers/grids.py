"""Small voxel grids for encoder and query tests, and a brute-force region-query oracle."""

from __future__ import annotations

import numpy as np

from vln3d.stages.voxelize import Params as VoxParams
from vln3d.stages.voxelize import voxelize


def grid(seed: int):
    """A random room-like cloud: a floor, walls and a few furniture blobs, voxelized."""
    rng = np.random.default_rng(seed)
    parts = [np.column_stack([rng.uniform(-5, 5, (4000, 2)), np.full(4000, -1.4)])]
    labels = [np.full(4000, 3)]  # floor
    for x in (-5, 5):
        parts.append(np.column_stack([np.full(2000, x), rng.uniform(-5, 5, 2000), rng.uniform(-1.4, 1.2, 2000)]))
        labels.append(np.zeros(2000, int))  # wall
    for c in (7, 15, 19, 23, 36):
        centre = rng.uniform(-4, 4, 2)
        blob = np.column_stack([centre + rng.normal(0, 0.3, (500, 2)), rng.uniform(-1.4, -0.6, 500)])
        parts.append(blob)
        labels.append(np.full(500, c))
    pts = (np.concatenate(parts) * 1000).astype(np.int16)
    return voxelize(pts, np.concatenate(labels).astype(np.uint8), VoxParams())


def brute(g, q):
    cells = {}
    off = g["offsets"]
    for i, c in enumerate(g["coords"].tolist()):
        cells[tuple(c)] = set(g["classes"][off[i]:off[i + 1]].tolist())
    out = []
    for x1, y1, z1, x2, y2, z2, c in q.tolist():
        out.append(int(any(c in cls for (x, y, z), cls in cells.items()
                           if x1 <= x < x2 and y1 <= y < y2 and z1 <= z < z2)))
    return np.array(out)
