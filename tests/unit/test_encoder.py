"""The encoder turns a batch of voxelized viewpoints into the paper's 2048 x 4 x 4 F_sem."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vln3d.models.encoder import EncoderConfig, SemanticEncoder
from vln3d.models.voxels import sparse_batch
from vln3d.stages.voxelize import Params, voxelize


def grids(n: int):
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        pts = rng.integers(-7000, 7000, size=(3000, 3))
        pts[:, 2] //= 2
        out.append(voxelize(pts.astype(np.int16), rng.integers(0, 150, 3000).astype(np.uint8), Params()))
    return out


def test_paper_shape_and_gradients():
    torch.manual_seed(0)
    coords, feats = sparse_batch(grids(2))
    enc = SemanticEncoder(EncoderConfig(widths=(8, 8, 16, 16, 32)))
    out = enc(torch.from_numpy(coords), torch.from_numpy(feats), 2)
    assert out.shape == (2, 2048, 4, 4)
    out.square().mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in enc.parameters())


def test_viewpoints_do_not_leak_into_each_other():
    torch.manual_seed(0)
    g = grids(2)
    enc = SemanticEncoder(EncoderConfig(widths=(8, 8, 8, 8, 8), out_channels=16)).eval()
    c2, f2 = sparse_batch(g)
    c1, f1 = sparse_batch(g[:1])
    both = enc(torch.from_numpy(c2), torch.from_numpy(f2), 2)
    alone = enc(torch.from_numpy(c1), torch.from_numpy(f1), 1)
    torch.testing.assert_close(both[:1], alone, atol=1e-5, rtol=1e-5)


def test_grid_and_stages_must_agree():
    with pytest.raises(ValueError, match="stages take"):
        SemanticEncoder(EncoderConfig(widths=(8, 8, 8)))
    small = SemanticEncoder(EncoderConfig(widths=(8, 8, 8), grid=(32, 32, 8), out_channels=4))
    x = torch.tensor([[0, 1, 2, 3], [0, 30, 31, 7]])
    assert small(x, torch.ones(2, 150), 1).shape == (1, 4, 4, 4)
