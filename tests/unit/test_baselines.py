"""Reference answers: the tile rule is exact at one-cell tiles on full-height boxes; the prior and
the volume rule are at chance on matched queries but not on paper-style ones."""

from __future__ import annotations

import numpy as np
import pytest

from grids import grid
from vln3d.models.baselines import class_prior, histogram_mlp, tile_rule, volume_rule
from vln3d.models.pretraining import balanced_accuracy
from vln3d.models.queries import BoxCounter, answer, matched_queries, paper_queries


def items(seeds, sampler):
    out = []
    for s in seeds:
        g = grid(s)
        c = BoxCounter(g)
        rng = np.random.default_rng(s)
        q, lab = (paper_queries(c, rng, 40, (4, 4, 2), (48, 48, 16)) if sampler == "paper"
                  else matched_queries(c, rng, 64, (4, 4, 2), (32, 32, 12), 6, 64))
        out.append((g, q, lab))
    return out


def test_tile_rule_is_exact_for_one_cell_tiles_on_full_height_boxes():
    g = grid(0)
    q = np.array([[x, y, 0, x + w, y + w, 32, c] for x, y, w, c in
                  [(0, 0, 10, 0), (40, 40, 20, 3), (60, 10, 30, 7), (100, 100, 5, 15)]], dtype=np.int16)
    truth = answer(BoxCounter(g), q)
    np.testing.assert_array_equal(tile_rule([(g, q, truth)], 1), truth)


def test_shortcuts_work_on_paper_queries_and_fail_on_matched_ones():
    train_p, test_p = items(range(0, 6), "paper"), items(range(6, 9), "paper")
    train_m, test_m = items(range(0, 6), "matched"), items(range(6, 9), "matched")
    lab_m = np.concatenate([i[2] for i in test_m])
    _, prior_m = balanced_accuracy(class_prior(train_m, test_m), lab_m)
    _, vol_m = balanced_accuracy(volume_rule(train_m, test_m), lab_m)
    assert prior_m == 0.5 and vol_m < 0.62  # matched: size and frequency say (almost) nothing
    lab_p = np.concatenate([i[2] for i in test_p])
    _, vol_p = balanced_accuracy(volume_rule(train_p, test_p), lab_p)
    assert vol_p > vol_m
    _, tile_m = balanced_accuracy(tile_rule(test_m, 8), lab_m)
    assert tile_m > 0.7  # the information is in the grid


@pytest.mark.slow
def test_histogram_mlp_beats_chance_on_paper_queries():
    train, test = items(range(0, 4), "paper"), items(range(4, 6), "paper")
    pred = histogram_mlp(train, test, max_epochs=20, patience=3)
    assert len(pred) == sum(len(i[1]) for i in test) and set(np.unique(pred)) <= {0, 1}
    _, bacc = balanced_accuracy(pred, np.concatenate([i[2] for i in test]))
    assert bacc > 0.53  # 0.576 measured: the class histogram carries the shortcut paper queries allow
