"""The encoder's input: sparse voxel grids of a batch of viewpoints as coordinates + features.

``coords`` (K, 4) int32 = (batch index, ix, iy, iz); ``features`` (K, num_classes) float32 =
per-class point counts. Built per batch from the stored CSR form; the dense K x 150 matrix only
ever exists in memory, for the batch at hand.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

GRID_KEYS = ("coords", "offsets", "classes", "counts", "shape")  # the outputs of the voxelize stage


def grids_of(grid: Mapping[str, Mapping[str, np.ndarray]], ids: Sequence[str],
             expected: Sequence[int]) -> dict[str, dict[str, np.ndarray]]:
    """Per-viewpoint grids (``{partition id: {output: array}}``, what a coarser stage receives),
    each checked against the grid size the network was built for."""
    out = {}
    for i in ids:
        g = {k: np.asarray(v) for k, v in grid[i].items()}
        if tuple(int(n) for n in g["shape"]) != tuple(expected):
            raise ValueError(f"{i}: its voxel grid is {tuple(int(n) for n in g['shape'])} cells, but the encoder "
                             f"was built for {tuple(expected)} (pretrain.encoder.grid)")
        out[i] = g
    return out


def sparse_batch(grids: Sequence[Mapping[str, np.ndarray]], num_classes: int = 150) -> tuple[np.ndarray, np.ndarray]:
    """Stack voxelize outputs (coords, offsets, classes, counts) of several viewpoints."""
    coords, feats = [], []
    for b, g in enumerate(grids):
        c = np.asarray(g["coords"])
        offsets = np.asarray(g["offsets"]).astype(np.int64)
        cell = np.repeat(np.arange(len(c)), np.diff(offsets))
        f = np.zeros((len(c), num_classes), dtype=np.float32)
        f[cell, np.asarray(g["classes"]).astype(np.int64)] = np.asarray(g["counts"], dtype=np.float32)
        coords.append(np.column_stack([np.full(len(c), b, dtype=np.int32), c.astype(np.int32)]))
        feats.append(f)
    if not coords:
        return np.zeros((0, 4), np.int32), np.zeros((0, num_classes), np.float32)
    return np.concatenate(coords), np.concatenate(feats)
