"""Grid and queries are augmented consistently; labels always hold on the augmented grid."""

from __future__ import annotations

import numpy as np

from grids import brute, grid
from vln3d.models.augment import AugmentParams, augment
from vln3d.models.queries import BoxCounter, paper_queries


def test_identity_transform_changes_nothing():
    g = grid(0)
    q, lab = paper_queries(BoxCounter(g), np.random.default_rng(0), 20, (4, 4, 2), (32, 32, 12))
    p = AugmentParams(rotate_deg=0, scale=(1, 1), translate_cells=0, noise_cells=0)
    out, q2, lab2 = augment(g, q, np.random.default_rng(1), p)
    for k in ("coords", "offsets", "classes", "counts", "shape"):
        np.testing.assert_array_equal(out[k], g[k])
    np.testing.assert_array_equal(q2, q)
    np.testing.assert_array_equal(lab2, lab)


def test_augmented_labels_are_correct_and_counts_kept():
    g = grid(1)
    q, _ = paper_queries(BoxCounter(g), np.random.default_rng(0), 20, (4, 4, 2), (32, 32, 12))
    out, q2, lab2 = augment(g, q, np.random.default_rng(2), AugmentParams(scale=(1.0, 1.0), translate_cells=0))
    np.testing.assert_array_equal(lab2[:200], brute(out, q2[:200]))
    assert out["counts"].sum() <= g["counts"].sum() and out["counts"].sum() > 0.85 * g["counts"].sum()
    assert np.all(q2[:, 3:6] > q2[:, :3]) and np.all(q2[:, 3:6] <= out["shape"])
    assert np.all(np.diff(out["offsets"]) > 0)


def test_holes_and_spurious_cells():
    g = grid(2)
    holes, _, _ = augment(g, np.zeros((0, 7), np.int16), np.random.default_rng(0),
                          AugmentParams(rotate_deg=0, scale=(1, 1), translate_cells=0, noise_cells=0, drop=0.3))
    assert 0.6 * len(g["coords"]) < len(holes["coords"]) < 0.8 * len(g["coords"])
    extra, _, _ = augment(g, np.zeros((0, 7), np.int16), np.random.default_rng(0),
                          AugmentParams(rotate_deg=0, scale=(1, 1), translate_cells=0, noise_cells=0, spurious=0.2))
    assert len(extra["coords"]) > 1.1 * len(g["coords"])
