"""A box-pooling region-query head: F_sem decoded to a coarse per-class map, pooled in the box.

The design step of the region-query study (docs/results.md). The paper's head asks one attention
query of 16 untagged tokens and has to learn where each token lies from content alone; this head
makes geometry explicit instead. F_sem (B, D, 4, 4) — the very tensor the navigator receives — is
decoded by a small transposed-conv stack to per-class logits on a ``decode_xy`` x ``decode_xy`` x
``decode_z`` map (16 x 16 x 4 = 1 m x 1 m x 2 m cells on the paper's grid), and "is class c in box
B?" is answered from the map cells the box overlaps, each weighted by the fraction w_iB of it inside
the box: by default the best-covered evidence, max_i (logit_ic + log w_iB), or a noisy-OR,
P(c in B) = 1 - prod_i (1 - p_ic) ** w_iB (which many slightly positive cells of a large box
inflate); then a learned affine calibration. F_sem stays the only path from
the encoder to the answer, so whatever the head learns about where things are has to be in F_sem.

The same map also gives a dense target — the class presence of every map cell, i.e. the region
queries of all aligned boxes at once — which :func:`dense_targets` builds for an optional
auxiliary loss.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import nn


class BoxPoolHead(nn.Module):
    """F_sem -> per-class logits map; queries answered by overlap-weighted noisy-OR pooling."""

    def __init__(self, dim: int, num_classes: int, in_xy: int, decode_xy: int, decode_z: int, width: int,
                 pool: str = "max") -> None:
        super().__init__()
        if pool not in ("max", "noisy_or"):
            raise ValueError(f"head.pool {pool!r}: use 'max' or 'noisy_or'")
        self.pool_kind = pool
        self.calibration = nn.Parameter(torch.tensor([1.0, 0.0]))  # answer logit = a * pooled + b
        if decode_xy % in_xy or (decode_xy // in_xy) & (decode_xy // in_xy - 1):
            raise ValueError(f"head.decode_xy {decode_xy} must be {in_xy} times a power of two")
        self.num_classes, self.decode_xy, self.decode_z = num_classes, decode_xy, decode_z
        layers: list[nn.Module] = [nn.Conv2d(dim, width, 1), nn.GELU()]
        size = in_xy
        while size < decode_xy:
            layers += [nn.ConvTranspose2d(width, width, 2, stride=2), nn.GELU()]
            size *= 2
        layers += [nn.Conv2d(width, width, 3, padding=1), nn.GELU(), nn.Conv2d(width, num_classes * decode_z, 1)]
        self.decoder = nn.Sequential(*layers)
        nn.init.constant_(layers[-1].bias, -4.0)  # most map cells hold a given class rarely

    def add_skip(self, channels: int) -> None:
        """Also read an encoder stage at the map's resolution: a pointwise map to class logits,
        added to the decoded ones (see :class:`vln3d.models.pretraining.RegionQueryModel`)."""
        self.skip = nn.Conv3d(channels, self.num_classes, 1)

    def add_unfold(self, channels: int, width: int = 64) -> None:
        """Also read F_sem's folded channels, unfolded to the map's cells (an encoder with
        ``fold_stage``, :meth:`vln3d.models.encoder.SemanticEncoder.unfold`): a pointwise MLP to
        class logits, added to the decoded ones. Unlike the skip, this path is inside F_sem."""
        self.unfold_map = nn.Sequential(nn.Conv3d(channels, width, 1), nn.GELU(), nn.Conv3d(width, self.num_classes, 1))

    def decode(self, f_sem: torch.Tensor, skip: torch.Tensor | None = None, folded: torch.Tensor | None = None
               ) -> torch.Tensor:
        """(B, D, in_xy, in_xy) [+ stage features (B, C, X, Y, Z)] [+ F_sem's unfolded channels
        (B, F, X, Y, Z)] -> logits (B, classes, X, Y, Z)."""
        m = self.decoder(f_sem)
        b, _, h, w = m.shape
        maps = m.view(b, self.num_classes, self.decode_z, h, w).permute(0, 1, 3, 4, 2)
        if folded is not None:
            maps = maps + self.unfold_map(folded)
        return maps if skip is None else maps + self.skip(skip)

    def pool(self, maps: torch.Tensor, queries: torch.Tensor, grid: tuple[int, int, int]) -> torch.Tensor:
        """Maps (B, C, X, Y, Z) and queries (B, Q, 7) -> two-way logits (B, Q, 2) = [0, logit P]."""
        b, q = queries.shape[:2]
        rows = queries.reshape(b * q, 7).long()
        bidx = torch.arange(b, device=queries.device).repeat_interleave(q)
        cls = rows[:, 6].clamp(0, self.num_classes - 1)
        logits = maps[bidx, cls]  # (B*Q, X, Y, Z)
        sx, sy, sz = (g / n for g, n in zip(grid, maps.shape[2:], strict=True))
        wx = _overlap(rows[:, 0], rows[:, 3], maps.shape[2], sx)
        wy = _overlap(rows[:, 1], rows[:, 4], maps.shape[3], sy)
        wz = _overlap(rows[:, 2], rows[:, 5], maps.shape[4], sz)
        w = (wx[:, :, None, None] * wy[:, None, :, None] * wz[:, None, None, :]).flatten(1)
        logits = logits.flatten(1)
        if self.pool_kind == "max":
            # the best-covered evidence: max over overlapped cells of logit + log(fraction inside)
            pooled = (logits + torch.log(w.clamp(min=1e-6))).masked_fill(w <= 0, -1e4).max(1).values
        else:
            log_absent = (-(w * nn.functional.softplus(logits)).sum(1)).clamp(max=-1e-7)  # log(1 - P)
            pooled = torch.log(-torch.expm1(log_absent)) - log_absent
        logit = self.calibration[0] * pooled + self.calibration[1]
        return torch.stack([torch.zeros_like(logit), logit], dim=-1).view(b, q, 2)


def _overlap(lo: torch.Tensor, hi: torch.Tensor, n: int, size: float) -> torch.Tensor:
    """Fraction of each of the ``n`` map cells (``size`` grid cells wide) inside [lo, hi): (Q, n)."""
    edges = torch.arange(n, device=lo.device, dtype=torch.float32) * size
    inside = torch.minimum(hi.float()[:, None], edges + size) - torch.maximum(lo.float()[:, None], edges)
    return inside.clamp(min=0) / size


def dense_targets(grids: Sequence[Mapping[str, np.ndarray]], num_classes: int, map_shape: tuple[int, int, int]
                  ) -> torch.Tensor:
    """Class presence of every map cell: (B, num_classes, X, Y, Z) float 0/1."""
    out = np.zeros((len(grids), num_classes, *map_shape), dtype=np.float32)
    for i, g in enumerate(grids):
        shape = np.asarray(g["shape"]).astype(np.int64)
        coords = np.asarray(g["coords"]).astype(np.int64)
        cell = np.repeat(np.arange(len(coords)), np.diff(np.asarray(g["offsets"]).astype(np.int64)))
        classes = np.asarray(g["classes"]).astype(np.int64)
        keep = classes < num_classes
        m = coords[cell[keep]] * np.asarray(map_shape) // shape
        out[i, classes[keep], m[:, 0], m[:, 1], m[:, 2]] = 1.0
    return torch.from_numpy(out)
