"""Sparse 3D convolution in pure PyTorch: gather-scatter over hashed coordinates.

A sparse tensor is ``coords`` (K, 4) int64 ``(batch, x, y, z)`` + ``feats`` (K, C) on a grid of
``spatial`` cells. For each kernel offset the engine looks the neighbour of every output site up
in the sorted coordinate hashes (``torch.searchsorted``), gathers the input features, multiplies
by that offset's weight and scatter-adds into the output — the same arithmetic as a dense
``conv3d`` (cross-correlation) restricted to the active sites, forward and backward (tested).

- :class:`SubMConv3d` (submanifold): output sites = input sites, stride 1, 'same' padding.
- :class:`SparseConv3d`: stride/padding like ``nn.Conv3d``; output sites = every site whose
  receptive field holds an active input.

Runs on any device; on a GPU the ``spconv`` backend is usually faster (see :mod:`encoder`).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
from torch import nn


@dataclass
class SparseTensor:
    coords: torch.Tensor  # (K, 4) int64: batch, x, y, z
    feats: torch.Tensor  # (K, C)
    spatial: tuple[int, int, int]
    batch_size: int

    def keys(self) -> torch.Tensor:
        return hash_coords(self.coords, self.spatial)

    def dense(self) -> torch.Tensor:
        """(B, C, X, Y, Z) with zeros at inactive sites."""
        out = self.feats.new_zeros((self.batch_size, self.feats.shape[1], *self.spatial))
        c = self.coords
        out[c[:, 0], :, c[:, 1], c[:, 2], c[:, 3]] = self.feats
        return out

    def replace(self, feats: torch.Tensor) -> SparseTensor:
        return SparseTensor(self.coords, feats, self.spatial, self.batch_size)


def hash_coords(coords: torch.Tensor, spatial: tuple[int, int, int]) -> torch.Tensor:
    X, Y, Z = spatial
    c = coords.long()
    return ((c[:, 0] * X + c[:, 1]) * Y + c[:, 2]) * Z + c[:, 3]


def _lookup(sorted_keys: torch.Tensor, order: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
    """Row index of each query key in the input, or -1."""
    pos = torch.searchsorted(sorted_keys, query).clamp(max=max(len(sorted_keys) - 1, 0))
    if len(sorted_keys) == 0:
        return torch.full_like(query, -1)
    found = sorted_keys[pos] == query
    return torch.where(found, order[pos], torch.full_like(pos, -1))


def _triple(v: int | tuple[int, int, int]) -> tuple[int, int, int]:
    return (v, v, v) if isinstance(v, int) else tuple(v)  # type: ignore[return-value]


class _SparseConvBase(nn.Module):
    def __init__(self, cin: int, cout: int, kernel: int | tuple[int, int, int], bias: bool) -> None:
        super().__init__()
        self.kernel = _triple(kernel)
        self.offsets = list(itertools.product(*(range(k) for k in self.kernel)))
        # weight in nn.Conv3d layout (Cout, Cin, kx, ky, kz), so dense checkpoints load as they are
        self.weight = nn.Parameter(torch.empty(cout, cin, *self.kernel))
        self.bias = nn.Parameter(torch.zeros(cout)) if bias else None
        nn.init.kaiming_uniform_(self.weight, a=5**0.5)

    def _gather_scatter(self, x: SparseTensor, out_coords: torch.Tensor, in_pos) -> torch.Tensor:
        """Sum over kernel offsets of W[o] @ x[in_pos(o)] for every output site."""
        keys = x.keys()
        sorted_keys, order = torch.sort(keys)
        out = x.feats.new_zeros((len(out_coords), self.weight.shape[0]))
        for o in self.offsets:
            src = in_pos(out_coords, o)
            inside = ((src[:, 1:] >= 0) & (src[:, 1:] < torch.tensor(x.spatial, device=src.device))).all(1)
            idx = torch.full((len(src),), -1, dtype=torch.long, device=src.device)
            if inside.any():
                idx[inside] = _lookup(sorted_keys, order, hash_coords(src[inside], x.spatial))
            hit = idx >= 0
            if hit.any():
                w = self.weight[:, :, o[0], o[1], o[2]]  # (Cout, Cin)
                out = out.index_add(0, hit.nonzero().squeeze(1), x.feats[idx[hit]] @ w.t())
        if self.bias is not None:
            out = out + self.bias
        return out


class SubMConv3d(_SparseConvBase):
    """Submanifold convolution: odd kernel, stride 1; output only at the input's active sites."""

    def __init__(self, cin: int, cout: int, kernel: int = 3, bias: bool = True) -> None:
        super().__init__(cin, cout, kernel, bias)
        if any(k % 2 == 0 for k in self.kernel):
            raise ValueError("a submanifold kernel must be odd")
        self.pad = tuple(k // 2 for k in self.kernel)

    def forward(self, x: SparseTensor) -> SparseTensor:
        pad = torch.tensor([0, *self.pad], device=x.coords.device)

        def in_pos(q: torch.Tensor, o: tuple[int, int, int]) -> torch.Tensor:
            return q - pad + torch.tensor([0, *o], device=q.device)

        return x.replace(self._gather_scatter(x, x.coords, in_pos))


class SparseConv3d(_SparseConvBase):
    """Strided sparse convolution (``nn.Conv3d`` semantics for stride and padding)."""

    def __init__(self, cin: int, cout: int, kernel: int | tuple[int, int, int] = 2,
                 stride: int | tuple[int, int, int] = 2, padding: int | tuple[int, int, int] = 0,
                 bias: bool = True) -> None:
        super().__init__(cin, cout, kernel, bias)
        self.stride, self.padding = _triple(stride), _triple(padding)

    def out_spatial(self, spatial: tuple[int, int, int]) -> tuple[int, int, int]:
        return tuple((n + 2 * p - k) // s + 1 for n, p, k, s in
                     zip(spatial, self.padding, self.kernel, self.stride, strict=True))  # type: ignore[return-value]

    def forward(self, x: SparseTensor) -> SparseTensor:
        dev = x.coords.device
        stride = torch.tensor([1, *self.stride], device=dev)
        pad = torch.tensor([0, *self.padding], device=dev)
        spatial = self.out_spatial(x.spatial)
        bound = torch.tensor([x.batch_size, *spatial], device=dev)
        cands = []
        for o in self.offsets:  # q = (p + pad - o) / stride where that is a whole site
            num = x.coords + pad - torch.tensor([0, *o], device=dev)
            ok = ((num % stride) == 0).all(1)
            q = torch.div(num[ok], stride, rounding_mode="floor")
            ok = ((q >= 0) & (q < bound)).all(1)
            cands.append(q[ok])
        out_coords = torch.unique(torch.cat(cands), dim=0) if cands else x.coords[:0]

        def in_pos(q: torch.Tensor, o: tuple[int, int, int]) -> torch.Tensor:
            return q * stride - pad + torch.tensor([0, *o], device=dev)

        feats = self._gather_scatter(x, out_coords, in_pos)
        return SparseTensor(out_coords, feats, spatial, x.batch_size)


class SparseBatchNorm(nn.BatchNorm1d):
    """BatchNorm over the active sites' features."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        return x.replace(super().forward(x.feats))


class SparseReLU(nn.Module):
    def forward(self, x: SparseTensor) -> SparseTensor:
        return x.replace(torch.relu(x.feats))
