"""Region-query samplers: labels against brute force, balance, and the matched pairing."""

from __future__ import annotations

import numpy as np
import pytest

from grids import brute, grid
from vln3d.models.queries import BoxCounter, answer, answer_sparse, matched_queries, paper_queries
from vln3d.pipeline import Partition
from vln3d.stages.sample_queries import Params, sample_queries


@pytest.mark.parametrize("seed", [0, 1])
def test_paper_queries_are_correct_and_balanced(seed):
    g = grid(seed)
    counter = BoxCounter(g)
    q, lab = paper_queries(counter, np.random.default_rng(seed), 40, (4, 4, 2), (48, 48, 16))
    assert len(q) > 50
    np.testing.assert_array_equal(lab[:300], brute(g, q[:300]))
    np.testing.assert_array_equal(answer(counter, q), lab)
    np.testing.assert_array_equal(answer_sparse(g, q), lab)
    for c in np.unique(q[:, 6]):
        sel = q[:, 6] == c
        assert lab[sel].sum() >= (1 - lab[sel]).sum()  # negatives truncated to the positives
    boxes = {tuple(r[:6]) for r in q.tolist()}
    for b in boxes:  # every box holds at least one occupied cell
        assert counter.count(-1, np.array([b[:3]]), np.array([b[3:]]))[0] > 0


def test_matched_pairs_share_class_size_and_height():
    g = grid(2)
    counter = BoxCounter(g)
    q, lab = matched_queries(counter, np.random.default_rng(0), 64, (4, 4, 2), (32, 32, 12), 6, 64)
    assert len(q) >= 20 and len(q) % 2 == 0
    np.testing.assert_array_equal(answer(counter, q), lab)
    np.testing.assert_array_equal(brute(g, q), lab)
    pos, neg = q[0::2].astype(int), q[1::2].astype(int)
    assert np.all(lab[0::2] == 1) and np.all(lab[1::2] == 0)
    assert np.all(pos[:, 6] == neg[:, 6])
    np.testing.assert_array_equal(pos[:, 3:6] - pos[:, :3], neg[:, 3:6] - neg[:, :3])
    np.testing.assert_array_equal(pos[:, [2, 5]], neg[:, [2, 5]])
    assert np.all(np.any(pos[:, :2] != neg[:, :2], axis=1))
    # no shortcut: box volume and height say nothing about the answer
    vol = np.prod(q[:, 3:6].astype(int) - q[:, :3], axis=1)
    assert vol[lab == 1].mean() == vol[lab == 0].mean()


def test_stage_is_seeded_per_partition():
    g = grid(3)
    a = sample_queries(g, p=Params(), partition=Partition("s", "v1"))
    b = sample_queries(g, p=Params(), partition=Partition("s", "v1"))
    c = sample_queries(g, p=Params(), partition=Partition("s", "v2"))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["paper"], c["paper"])
    assert a["paper"].dtype == np.int16 and a["matched"].shape[1] == 7


def test_empty_grid_gives_no_queries():
    empty = {"coords": np.zeros((0, 3), np.int16), "offsets": np.zeros(1, np.int32),
             "classes": np.zeros(0, np.uint8), "counts": np.zeros(0, np.uint32),
             "shape": np.array([128, 128, 32], np.int16)}
    out = sample_queries(empty, p=Params(), partition=Partition("s", "v"))
    assert all(len(v) == 0 for v in out.values())
