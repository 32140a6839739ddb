"""The 3D semantic encoder: sparse voxel grid (K x 150 class counts) -> dense F_sem.

Stem (pointwise 150 -> widths[0], then submanifold 3^3) then ``len(widths)`` stages of [strided 2^3
sparse conv -> BN -> ReLU -> submanifold 3^3 -> BN -> ReLU], halving each axis until it reaches the
output size (the paper's 128 x 128 x 32 grid -> 4 x 4 x 1 after five stages), then a dense 1x1 projection to
``out_channels``: F_sem of shape (B, out_channels, 4, 4), i.e. 16 tokens (2048 in the paper).
Input features are log(1 + count). Backend (:meth:`SemanticEncoder.use_backend`): the
pure-PyTorch gather-scatter convolutions of :mod:`vln3d.models.sparse_conv`, which run anywhere
(the default), or spconv where it is installed and correct (:mod:`vln3d.models.spconv_backend`).
The weights and checkpoints are the same for both.

Fold (``fold_stage`` >= 0, a named extension: configs/study-fold.yaml, docs/encoder.md): the
output of that stage (16 x 16 x 4 cells of 1 m x 1 m x 2 m on the paper's grid after stage 2),
projected pointwise to ``fold_channels`` and folded space-to-depth into the 4 x 4 tokens (each
token then also holds the 4 x 4 x 4 cells under it), makes the last ``fold_channels`` x 64
channels of F_sem; the deep projection makes the first ones. F_sem keeps its shape, and what the
encoder knows at 1 m reaches every reader of F_sem, the navigator included.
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
        folded = self.fold_width()
        if folded >= cfg.out_channels:
            raise ValueError(f"encoder.fold_channels {cfg.fold_channels} folds into {folded} of F_sem's "
                             f"{cfg.out_channels} channels: leave some to the deep projection")
        if folded:
            self.fold = nn.Conv3d(cfg.widths[cfg.fold_stage], cfg.fold_channels, 1)
        self.head = nn.Conv2d(prev, cfg.out_channels - folded, 1)
        self.backend = "torch"

    def fold_cells(self) -> tuple[int, int, int]:
        """Cells of the fold stage under one F_sem token (x, y, z); (0, 0, 0) without a fold."""
        if self.cfg.fold_stage < 0:
            return (0, 0, 0)
        if not 0 <= self.cfg.fold_stage < len(self.cfg.widths) or self.cfg.fold_channels < 1:
            raise ValueError(f"encoder.fold_stage {self.cfg.fold_stage} needs 0 <= stage < {len(self.cfg.widths)} "
                             f"and fold_channels >= 1 (got {self.cfg.fold_channels})")
        _, size = self.stage_shape(self.cfg.fold_stage)
        return (size[0] // self.cfg.out_xy, size[1] // self.cfg.out_xy, size[2])

    def fold_width(self) -> int:
        """F_sem channels the fold fills (its last ones): fold_channels x the cells per token."""
        rx, ry, rz = self.fold_cells()
        return self.cfg.fold_channels * rx * ry * rz

    def unfold(self, f_sem: torch.Tensor) -> torch.Tensor:
        """F_sem's folded channels back on the fold stage's grid: (B, fold_channels, X, Y, Z)."""
        rx, ry, rz = self.fold_cells()
        b, _, n, m = f_sem.shape
        x = f_sem[:, f_sem.shape[1] - self.fold_width():].reshape(b, self.cfg.fold_channels, rx, ry, rz, n, m)
        return x.permute(0, 1, 5, 2, 6, 3, 4).reshape(b, self.cfg.fold_channels, n * rx, m * ry, rz)

    def _fold(self, stage: torch.Tensor) -> torch.Tensor:
        """(B, C, X, Y, Z) stage output -> (B, fold_channels x cells per token, 4, 4)."""
        rx, ry, rz = self.fold_cells()
        x = self.fold(stage)
        b, c, nx, ny, _ = x.shape
        x = x.reshape(b, c, nx // rx, rx, ny // ry, ry, rz).permute(0, 1, 3, 5, 6, 2, 4)
        return x.reshape(b, c * rx * ry * rz, nx // rx, ny // ry)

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
        kept = folded = None
        for i, block in enumerate(self.blocks):
            for m in block:
                x = m(x)
            if i in (keep, self.cfg.fold_stage):
                stage = x.dense()
                kept = stage if i == keep else kept
                folded = self._fold(stage) if i == self.cfg.fold_stage else folded
        dense = x.dense()[..., 0]  # (B, C, out_xy, out_xy): z is down to one cell
        f_sem = self.head(dense)
        return (f_sem if folded is None else torch.cat([f_sem, folded], dim=1)), kept

    def stage_shape(self, stage: int) -> tuple[int, tuple[int, int, int]]:
        """(channels, spatial size) of the output of ``stage``."""
        size = list(self.cfg.grid)
        for _ in range(stage + 1):
            size = [n // 2 if n > (self.cfg.out_xy if a < 2 else 1) else n for a, n in enumerate(size)]
        return self.cfg.widths[stage], (size[0], size[1], size[2])
