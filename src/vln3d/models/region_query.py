"""The region-query head of the pretext task (the paper's section 3.1).

q = MLP([x1, x2, y1, y2, z1, z2; W_c c]) (box corners normalised by the grid size, c one-hot so
W_c c is a learned class embedding), h = MultiheadAttention(q, K = V = the F_sem tokens),
p(answer) = softmax(W_h h + W_q q). Optional Fourier features of the box coordinates (0 = the
paper's raw coordinates).
"""

from __future__ import annotations

import torch
from torch import nn

from vln3d.models.configs import HeadConfig


def tokens(f_sem: torch.Tensor) -> torch.Tensor:
    """(B, D, H, W) F_sem -> (B, H*W, D) tokens (16 for the paper's 4 x 4)."""
    return f_sem.flatten(2).transpose(1, 2)


def box_features(queries: torch.Tensor, grid: tuple[int, int, int], fourier: int) -> torch.Tensor:
    """Query rows (..., 7) in cells -> (..., 6 * (1 + 2 * fourier)) in [0, 1] (x1, x2, y1, y2, z1, z2)."""
    size = torch.tensor([grid[0], grid[0], grid[1], grid[1], grid[2], grid[2]], dtype=torch.float32,
                        device=queries.device)
    b = queries[..., [0, 3, 1, 4, 2, 5]].float() / size
    if fourier <= 0:
        return b
    freq = (2.0 ** torch.arange(fourier, device=b.device, dtype=torch.float32)) * torch.pi
    ang = b[..., None] * freq
    return torch.cat([b, torch.sin(ang).flatten(-2), torch.cos(ang).flatten(-2)], dim=-1)


class RegionQueryHead(nn.Module):
    """Answers "is class c in box B?" from the encoder's tokens: logits (B, Q, 2)."""

    def __init__(self, cfg: HeadConfig = HeadConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        self.class_emb = nn.Embedding(cfg.num_classes, cfg.class_dim)
        in_dim = 6 * (1 + 2 * cfg.fourier) + cfg.class_dim
        self.mlp = nn.Sequential(nn.Linear(in_dim, cfg.hidden), nn.GELU(), nn.Linear(cfg.hidden, cfg.dim))
        self.attn = nn.MultiheadAttention(cfg.dim, cfg.heads, batch_first=True)
        self.w_h = nn.Linear(cfg.dim, 2)
        self.w_q = nn.Linear(cfg.dim, 2, bias=False)

    def forward(self, toks: torch.Tensor, queries: torch.Tensor, grid: tuple[int, int, int]) -> torch.Tensor:
        """``toks`` (B, T, dim), ``queries`` (B, Q, 7) int rows (x1, y1, z1, x2, y2, z2, c)."""
        q = self.mlp(torch.cat([box_features(queries, grid, self.cfg.fourier),
                                self.class_emb(queries[..., 6].long())], dim=-1))
        h, _ = self.attn(q, toks, toks, need_weights=False)
        return self.w_h(h) + self.w_q(q)
