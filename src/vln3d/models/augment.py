"""Augmentation of one voxel grid and its region queries, applied consistently.

The paper's affine transforms — rotation about the vertical axis, scaling, translation, noise —
move every occupied cell's centre (in cell units, about the grid centre) and re-quantise it;
cells that land together merge their class counts, cells that leave the grid are dropped.
Optional holes (dropped cells) and spurious cells (random class, count 1) follow. Each query box
is mapped by the same transform (the axis-aligned box around its transformed corners) and its
label is recomputed on the augmented grid, so labels are always right.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from vln3d.models.queries import answer_sparse


@dataclass(frozen=True)
class AugmentParams:
    rotate_deg: float = 180.0  # uniform in [-rotate_deg, rotate_deg] about z
    scale: tuple[float, float] = (0.9, 1.1)
    translate_cells: float = 4.0  # uniform xy shift, cells
    noise_cells: float = 0.25  # gaussian jitter of each cell centre, cells
    drop: float = 0.0  # fraction of occupied cells removed
    spurious: float = 0.0  # spurious cells added, as a fraction of the occupied ones
    num_classes: int = 150


def _transform(rng: np.random.Generator, p: AugmentParams, shape: np.ndarray):
    theta = np.deg2rad(rng.uniform(-p.rotate_deg, p.rotate_deg))
    s = rng.uniform(*p.scale)
    t = np.array([*rng.uniform(-p.translate_cells, p.translate_cells, 2), 0.0])
    R = np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 1]]) * s
    centre = np.array([shape[0] / 2, shape[1] / 2, shape[2] / 2])
    return lambda x: (x - centre) @ R.T + centre + t


def augment(grid: Mapping[str, np.ndarray], queries: np.ndarray, rng: np.random.Generator,
            p: AugmentParams) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """(augmented grid in the voxelize layout, mapped queries, their recomputed labels)."""
    shape = np.asarray(grid["shape"]).astype(np.int64)
    coords = np.asarray(grid["coords"]).astype(np.float64)
    offsets = np.asarray(grid["offsets"]).astype(np.int64)
    classes = np.asarray(grid["classes"]).astype(np.int64)
    counts = np.asarray(grid["counts"]).astype(np.int64)
    f = _transform(rng, p, shape)
    cell_of = np.repeat(np.arange(len(coords)), np.diff(offsets))
    centres = f(coords + 0.5) + rng.normal(0, p.noise_cells, coords.shape) * [1, 1, 0]
    new = np.floor(centres).astype(np.int64)
    keep_cell = np.all((new >= 0) & (new < shape), axis=1)
    if p.drop > 0:
        keep_cell &= rng.random(len(new)) >= p.drop
    ent = keep_cell[cell_of]
    ent_coords, ent_cls, ent_cnt = new[cell_of[ent]], classes[ent], counts[ent]
    if p.spurious > 0:
        n = round(p.spurious * len(coords))
        ent_coords = np.vstack([ent_coords, (rng.random((n, 3)) * shape).astype(np.int64)])
        ent_cls = np.concatenate([ent_cls, rng.integers(0, p.num_classes, n)])
        ent_cnt = np.concatenate([ent_cnt, np.ones(n, np.int64)])
    out = _merge(ent_coords, ent_cls, ent_cnt, shape)
    q = np.asarray(queries).astype(np.int64)
    if len(q):
        corners = np.stack([np.column_stack([q[:, 0 if i & 1 else 3], q[:, 1 if i & 2 else 4], q[:, 2 if i & 4 else 5]])
                            for i in range(8)], axis=1).astype(np.float64)
        mapped = f(corners.reshape(-1, 3)).reshape(-1, 8, 3)
        lo = np.clip(np.floor(mapped.min(1)), 0, shape - 1).astype(np.int64)
        hi = np.clip(np.ceil(mapped.max(1)), lo + 1, shape).astype(np.int64)
        lo[:, 2], hi[:, 2] = q[:, 2], q[:, 5]  # rotation about z and xy shifts keep the height range
        q = np.column_stack([lo, hi, q[:, 6]])
    labels = answer_sparse(out, q)
    return out, q.astype(np.int16), labels


def _merge(coords: np.ndarray, cls: np.ndarray, cnt: np.ndarray, shape: np.ndarray) -> dict[str, np.ndarray]:
    lin = (coords[:, 0] * shape[1] + coords[:, 1]) * shape[2] + coords[:, 2]
    key = lin * 256 + cls
    uk, inv = np.unique(key, return_inverse=True)
    summed = np.bincount(inv, weights=cnt).astype(np.uint32)
    cells, first = np.unique(uk // 256, return_index=True)
    offsets = np.append(first, len(uk)).astype(np.int32)
    xyz = np.column_stack([cells // (shape[1] * shape[2]), (cells // shape[2]) % shape[1], cells % shape[2]])
    return {"coords": xyz.astype(np.int16), "offsets": offsets, "classes": (uk % 256).astype(np.uint8),
            "counts": summed, "shape": shape.astype(np.int16)}
