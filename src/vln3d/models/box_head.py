"""A box-pooling region-query head: F_sem decoded to a coarse per-class map, pooled in the box.

The design step of the region-query study (docs/results.md). The paper's head asks one attention
query of 16 untagged tokens and has to learn where each token lies from content alone; this head
makes geometry explicit instead. F_sem (B, D, 4, 4) — the very tensor the navigator receives — is
decoded by a small transposed-conv stack to per-class logits on a ``decode_xy`` x ``decode_xy`` x
``decode_z`` map (16 x 16 x 4 = 1 m x 1 m x 2 m cells on the paper's grid), and "is class c in box
B?" is answered by a noisy-OR over the map cells the box overlaps, each weighted by the fraction
of it inside the box: P(c in B) = 1 - prod_i (1 - p_ic) ** w_iB. F_sem stays the only path from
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

    def __init__(self, dim: int, num_classes: int, in_xy: int, decode_xy: int, decode_z: int, width: int) -> None:
        super().__init__()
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

    def decode(self, f_sem: torch.Tensor) -> torch.Tensor:
        """(B, D, in_xy, in_xy) -> logits (B, num_classes, decode_xy, decode_xy, decode_z)."""
        m = self.decoder(f_sem)
        b, _, h, w = m.shape
        return m.view(b, self.num_classes, self.decode_z, h, w).permute(0, 1, 3, 4, 2)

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
        w = wx[:, :, None, None] * wy[:, None, :, None] * wz[:, None, None, :]
        log_absent = (-(w * nn.functional.softplus(logits)).flatten(1).sum(1)).clamp(max=-1e-7)  # log(1 - P)
        logit = torch.log(-torch.expm1(log_absent)) - log_absent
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
