"""The box-pooling region-query head: exact on an oracle map, skip-stage checks, the F_sem-only path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grids import brute, grid
from vln3d.models.box_head import BoxPoolHead, _overlap, dense_targets
from vln3d.models.encoder import EncoderConfig
from vln3d.models.pretraining import RegionQueryModel
from vln3d.models.region_query import HeadConfig

GRID = (128, 128, 32)


def aligned_queries(g, rng: np.random.Generator, n: int = 200) -> np.ndarray:
    """Boxes on the 16 x 16 x 4 map's cell edges (8 grid cells), classes present or not."""
    lo = rng.integers(0, [16, 16, 4], (n, 3))
    hi = lo + rng.integers(1, 5, (n, 3))
    hi = np.minimum(hi, [16, 16, 4])
    classes = rng.choice([*np.unique(g["classes"]).tolist(), 99], n)
    return np.column_stack([lo * 8, hi * 8, classes]).astype(np.int64)


@pytest.mark.parametrize("pool", ["max", "noisy_or"])
def test_an_oracle_map_answers_aligned_boxes_exactly(pool: str) -> None:
    g = grid(0)
    head = BoxPoolHead(8, 150, 4, 16, 4, 8, pool=pool)
    maps = dense_targets([g], 150, (16, 16, 4)) * 40 - 20
    q = aligned_queries(g, np.random.default_rng(1))
    with torch.no_grad():
        logits = head.pool(maps, torch.from_numpy(q)[None], GRID)[0]
    np.testing.assert_array_equal(logits.argmax(-1).numpy(), brute(g, q))


def test_overlap_fractions() -> None:
    w = _overlap(torch.tensor([4, 0]), torch.tensor([12, 24]), 4, 8.0)
    torch.testing.assert_close(w, torch.tensor([[0.5, 0.5, 0.0, 0.0], [1.0, 1.0, 1.0, 0.0]]))


def test_dense_targets_mark_each_class_in_its_map_cell() -> None:
    g = {"coords": np.array([[0, 0, 0], [127, 64, 31]]), "offsets": np.array([0, 2, 3]),
         "classes": np.array([3, 7, 149]), "counts": np.array([1, 1, 1]), "shape": np.array(GRID)}
    t = dense_targets([g], 150, (16, 16, 4))
    assert t.sum() == 3 and t[0, 3, 0, 0, 0] == t[0, 7, 0, 0, 0] == t[0, 149, 15, 8, 3] == 1


def test_skip_stage_must_match_the_map() -> None:
    enc = EncoderConfig(widths=(8, 8, 8, 8, 8), out_channels=16)
    with pytest.raises(ValueError, match=r"head.skip_stage 1 is \(32, 32, 8\), not the map's \(16, 16, 4\)"):
        RegionQueryModel(enc, HeadConfig(kind="box", dim=16, skip_stage=1))
    with pytest.raises(ValueError, match=r"head\.skip_stage 7"):
        RegionQueryModel(enc, HeadConfig(kind="box", dim=16, skip_stage=7))


@pytest.mark.slow
def test_the_f_sem_only_path_ignores_the_skip_and_both_paths_train() -> None:
    torch.manual_seed(0)
    enc = EncoderConfig(widths=(8, 8, 8, 8, 8), out_channels=16)
    model = RegionQueryModel(enc, HeadConfig(kind="box", dim=16, skip_stage=2, decode_width=8, hidden=8))
    g = grid(1)
    q = torch.from_numpy(aligned_queries(g, np.random.default_rng(2), 20))[None]
    model.eval()
    with_skip = model([g], q)
    model.use_skip = False
    without = model([g], q)
    assert not torch.allclose(with_skip, without)
    with torch.no_grad():
        model.head.skip.weight.mul_(5)  # the F_sem-only answer does not depend on the skip weights
    torch.testing.assert_close(model([g], q), without)
    model.use_skip = True
    model.train()
    labels = torch.from_numpy(brute(g, q[0].numpy()))[None]
    loss = model.loss([g], q, labels, torch.ones_like(labels, dtype=torch.bool), dense_weight=1.0, dense_pos_weight=3.0)
    loss.backward()
    assert model.head.skip.weight.grad.abs().sum() > 0
    assert model.head.decoder[0].weight.grad.abs().sum() > 0
    assert model.encoder.head.weight.grad.abs().sum() > 0  # F_sem's own projection is trained
