"""The region-query head: shapes, and it learns a small problem."""

from __future__ import annotations

import pytest
import torch

from vln3d.models.region_query import HeadConfig, RegionQueryHead, box_features, tokens


def test_shapes_and_features():
    head = RegionQueryHead(HeadConfig(dim=64, heads=8, hidden=32, fourier=3))
    f_sem = torch.randn(2, 64, 4, 4)
    q = torch.tensor([[[0, 0, 0, 64, 64, 16, 3], [10, 20, 2, 30, 40, 8, 149]]] * 2)
    out = head(tokens(f_sem), q, (128, 128, 32))
    assert out.shape == (2, 2, 2)
    feats = box_features(q, (128, 128, 32), 0)
    torch.testing.assert_close(feats[0, 0], torch.tensor([0, 0.5, 0, 0.5, 0, 0.5]))
    assert box_features(q, (128, 128, 32), 3).shape[-1] == 6 * 7


@pytest.mark.slow
def test_learns_which_token_holds_the_class():
    torch.manual_seed(0)
    head = RegionQueryHead(HeadConfig(dim=32, heads=4, hidden=32, num_classes=4))
    opt = torch.optim.AdamW(head.parameters(), lr=3e-3)
    B, Q = 16, 8
    toks = torch.randn(B, 16, 32)
    q = torch.randint(0, 60, (B, Q, 7))
    q[..., 3:6] = q[..., :3] + 4
    q[..., 6] = torch.randint(0, 4, (B, Q))
    # the answer: the class's "presence" bit written into token 0 of each sample
    presence = torch.randint(0, 2, (B, 4)).float()
    toks[:, 0, :4] = presence * 3
    target = presence.gather(1, q[..., 6]).long()
    losses = []
    for _ in range(150):
        loss = torch.nn.functional.cross_entropy(head(toks, q, (128, 128, 32)).flatten(0, 1), target.flatten())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0]
