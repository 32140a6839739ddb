"""The encoder's input: sparse voxel grids of a batch of viewpoints as coordinates + features.

``coords`` (K, 4) int32 = (batch index, ix, iy, iz); ``features`` (K, num_classes) float32 =
per-class point counts. Built per batch from the stored CSR form; the dense K x 150 matrix only
ever exists in memory, for the batch at hand.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

GRID_KEYS = ("coords", "offsets", "classes", "counts", "shape")  # the outputs of the voxelize stage


def gather_grids(inputs: Sequence[Mapping[str, np.ndarray]], ids: Sequence[str]) -> dict[str, dict[str, np.ndarray]]:
    """Per-viewpoint grids from the five per-output mappings a coarser stage receives
    (coords, offsets, classes, counts, shape, each ``{partition id: array}``)."""
    return {i: {k: np.asarray(src[i]) for k, src in zip(GRID_KEYS, inputs, strict=True)} for i in ids}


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
