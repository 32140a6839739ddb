"""The 3D semantic encoder: sparse voxel grid (K x 150 class counts) -> dense F_sem.

Stem (pointwise 150 -> widths[0], then submanifold 3^3) then ``len(widths)`` stages of [strided 2^3
sparse conv -> BN -> ReLU -> submanifold 3^3 -> BN -> ReLU], halving each axis until it reaches the
output size (the paper's 128 x 128 x 32 grid -> 4 x 4 x 1 after five stages), then a dense 1x1 projection to
``out_channels``: F_sem of shape (B, out_channels, 4, 4), i.e. 16 tokens (2048 in the paper).
Input features are log(1 + count). Backend (:meth:`SemanticEncoder.use_backend`): the
pure-PyTorch gather-scatter convolutions of :mod:`vln3d.models.sparse_conv`, which run anywhere
(the default), or spconv where it is installed and correct (:mod:`vln3d.models.spconv_backend`).
The weights and checkpoints are the same for both.
"""

from __future__ import annotations

import torch
from torch import nn

from vln3d.models.configs import EncoderConfig
from vln3d.models.sparse_conv import SparseBatchNorm, SparseConv3d, SparseReLU, SparseTensor, SubMConv3d
from vln3d.models.spconv_backend import resolve_backend


class SemanticEncoder(nn.Module):
    """Sparse grid -> (B, out_channels, out_xy, out_xy)."""

    def __init__(self, cfg: EncoderConfig = EncoderConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        c = cfg.widths[0]
        # a pointwise projection of the 150 class counts first, then a 3^3 submanifold conv:
        # 27 times fewer multiply-adds on the widest input than a 150-channel 3^3 conv
        self.stem = nn.ModuleList([SubMConv3d(cfg.in_channels, c, 1, bias=False), SparseBatchNorm(c), SparseReLU(),
                                   SubMConv3d(c, c, 3, bias=False), SparseBatchNorm(c), SparseReLU()])
        size = list(cfg.grid)
        blocks = []
        prev = c
        for w in cfg.widths:
            stride = tuple(2 if size[a] > (cfg.out_xy if a < 2 else 1) else 1 for a in range(3))
            kernel = tuple(2 if s == 2 else 1 for s in stride)
            size = [n // s for n, s in zip(size, stride, strict=True)]
            blocks.append(nn.ModuleList([SparseConv3d(prev, w, kernel, stride, bias=False), SparseBatchNorm(w),
                                         SparseReLU(), SubMConv3d(w, w, 3, bias=False), SparseBatchNorm(w),
                                         SparseReLU()]))
            prev = w
        if size != [cfg.out_xy, cfg.out_xy, 1]:
            raise ValueError(f"{len(cfg.widths)} stages take the {cfg.grid} grid to {size}, not "
                             f"{[cfg.out_xy, cfg.out_xy, 1]}: use more stages or another output size")
        self.blocks = nn.ModuleList(blocks)
        self.head = nn.Conv2d(prev, cfg.out_channels, 1)
        self.backend = "torch"

    def use_backend(self, name: str, where: str = "backend", training: bool = False,
                    threads: int | None = None) -> str:
        """Compute the sparse convolutions with ``name`` ('auto', 'torch' or 'spconv', resolved
        for the device the encoder is on, see :func:`resolve_backend`); returns the one chosen."""
        self.backend = resolve_backend(name, self.head.weight.device, where, training, threads)
        return self.backend

    def forward(self, coords: torch.Tensor, feats: torch.Tensor, batch_size: int) -> torch.Tensor:
        """``coords`` (K, 4) (batch, x, y, z), ``feats`` (K, in_channels) counts -> F_sem."""
        return self.features(coords, feats, batch_size)[0]

    def features(self, coords: torch.Tensor, feats: torch.Tensor, batch_size: int, keep: int = -1
                 ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(F_sem, the dense (B, C, X, Y, Z) output of stage ``keep``, or None when ``keep`` < 0)."""
        x = SparseTensor(coords.long(), torch.log1p(feats), tuple(self.cfg.grid), batch_size, backend=self.backend)
        for m in self.stem:
            x = m(x)
        kept = None
        for i, block in enumerate(self.blocks):
            for m in block:
                x = m(x)
            if i == keep:
                kept = x.dense()
        dense = x.dense()[..., 0]  # (B, C, out_xy, out_xy): z is down to one cell
        return self.head(dense), kept

    def stage_shape(self, stage: int) -> tuple[int, tuple[int, int, int]]:
        """(channels, spatial size) of the output of ``stage``."""
        size = list(self.cfg.grid)
        for _ in range(stage + 1):
            size = [n // 2 if n > (self.cfg.out_xy if a < 2 else 1) else n for a, n in enumerate(size)]
        return self.cfg.widths[stage], (size[0], size[1], size[2])
