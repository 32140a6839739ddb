"""Sparse 3D convolution in pure PyTorch: gather-scatter over hashed coordinates.

A sparse tensor is ``coords`` (K, 4) int64 ``(batch, x, y, z)`` + ``feats`` (K, C) on a grid of
``spatial`` cells. For each kernel offset the engine looks the neighbour of every output site up
by its cell key (a dense table of the grid's cells, or a sorted-key search on grids too large for
one; keys are linear in the coordinates, so an offset is one addition), gathers the input
features, multiplies by that offset's weight and scatter-adds into the output — the same arithmetic as a dense
``conv3d`` (cross-correlation) restricted to the active sites, forward and backward (tested).

- :class:`SubMConv3d` (submanifold): output sites = input sites, stride 1, 'same' padding.
- :class:`SparseConv3d`: stride/padding like ``nn.Conv3d``; output sites = every site whose
  receptive field holds an active input.

Runs on any device. A tensor made with ``backend="spconv"`` has the same layers computed by
spconv instead (:mod:`vln3d.models.spconv_backend`: on CUDA, or CPU inference with one thread).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import torch
from torch import nn

from vln3d.models import spconv_backend


@dataclass
class SparseTensor:
    coords: torch.Tensor  # (K, 4) int64: batch, x, y, z
    feats: torch.Tensor  # (K, C)
    spatial: tuple[int, int, int]
    batch_size: int
    # kernel maps computed for these coordinates, shared by every layer that uses them
    maps: dict = field(default_factory=dict, repr=False, compare=False)
    backend: str = "torch"  # or "spconv": who computes the convolutions on this tensor

    def __post_init__(self) -> None:
        if self.backend not in ("torch", "spconv"):
            raise ValueError(f"SparseTensor backend {self.backend!r}: use 'torch' or 'spconv'")

    def keys(self) -> torch.Tensor:
        return hash_coords(self.coords, self.spatial)

    def dense(self) -> torch.Tensor:
        """(B, C, X, Y, Z) with zeros at inactive sites."""
        out = self.feats.new_zeros((self.batch_size, self.feats.shape[1], *self.spatial))
        c = self.coords
        out[c[:, 0], :, c[:, 1], c[:, 2], c[:, 3]] = self.feats
        return out

    def replace(self, feats: torch.Tensor) -> SparseTensor:
        return SparseTensor(self.coords, feats, self.spatial, self.batch_size, self.maps, self.backend)


def hash_coords(coords: torch.Tensor, spatial: tuple[int, int, int]) -> torch.Tensor:
    X, Y, Z = spatial
    c = coords.long()
    return ((c[:, 0] * X + c[:, 1]) * Y + c[:, 2]) * Z + c[:, 3]


# an input's site index is a dense table of every cell (int32, 4 bytes a cell) up to this many
# cells, so a lookup is one gather; larger grids use a sorted-key search instead
DENSE_INDEX_CELLS = 1 << 26


class _SiteIndex:
    """Row of each active site of a tensor by cell key (see :func:`hash_coords`), or -1."""

    def __init__(self, x: SparseTensor) -> None:
        keys = x.keys()
        cells = x.batch_size * x.spatial[0] * x.spatial[1] * x.spatial[2]
        self.table: torch.Tensor | None = None
        if cells <= DENSE_INDEX_CELLS:
            self.table = torch.full((cells,), -1, dtype=torch.int32, device=keys.device)
            self.table[keys] = torch.arange(len(keys), dtype=torch.int32, device=keys.device)
        else:
            self.sorted, self.order = torch.sort(keys)

    def __call__(self, query: torch.Tensor) -> torch.Tensor:
        """Rows (int64) of the sites with keys ``query`` (all inside the grid), -1 where inactive."""
        if self.table is not None:
            return self.table[query].long()
        if len(self.sorted) == 0:
            return torch.full_like(query, -1)
        pos = torch.searchsorted(self.sorted, query).clamp(max=len(self.sorted) - 1)
        return torch.where(self.sorted[pos] == query, self.order[pos], torch.full_like(pos, -1))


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

    def _kernel_map(self, x: SparseTensor, base: torch.Tensor) -> list:
        """Per kernel offset o, the (output rows, input rows) it connects: output row r reads the
        input site at ``base[r] + o`` (``base``: (K', 4) batch and corner coordinates) if active."""
        index = x.maps.get("index")
        if index is None:
            index = x.maps["index"] = _SiteIndex(x)
        _, Y, Z = x.spatial
        base_key = hash_coords(base, x.spatial)  # keys are linear in the coordinates: key(b + o) = key(b) + key(o)
        inside = [[(base[:, a + 1] >= -v) & (base[:, a + 1] < n - v) for v in range(k)]
                  for a, (k, n) in enumerate(zip(self.kernel, x.spatial, strict=True))]
        pairs = []
        for o in self.offsets:
            rows = (inside[0][o[0]] & inside[1][o[1]] & inside[2][o[2]]).nonzero().squeeze(1)
            idx = index(base_key[rows] + ((o[0] * Y + o[1]) * Z + o[2])) if len(rows) else rows
            hit = idx >= 0
            pairs.append((rows[hit], idx[hit]))
        return pairs

    def _gather_scatter(self, x: SparseTensor, n_out: int, pairs: list) -> torch.Tensor:
        """Sum over kernel offsets of W[o] @ x[in] scattered to the output rows."""
        w = self.weight.flatten(2).permute(2, 1, 0)  # (offsets, Cin, Cout), offsets in itertools order
        out = _GatherScatter.apply(x.feats, w, n_out, pairs)
        if self.bias is not None:
            out = out + self.bias
        return out


class _GatherScatter(torch.autograd.Function):
    """out[o_rows] += feats[i_rows] @ W[o] over offsets; saves only ``feats`` and ``W`` (the
    gathered rows are recomputed in backward), so memory stays at the activations."""

    @staticmethod
    def forward(ctx, feats: torch.Tensor, w: torch.Tensor, n_out: int, pairs: list) -> torch.Tensor:
        out = feats.new_zeros((n_out, w.shape[2]))
        for k, (o_rows, i_rows) in enumerate(pairs):
            if len(o_rows):  # under bf16 autocast the product is bf16: summed in the features' dtype
                out.index_add_(0, o_rows, (feats[i_rows] @ w[k]).to(out.dtype))
        ctx.save_for_backward(feats, w)
        ctx.pairs = pairs
        return out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        feats, w = ctx.saved_tensors
        grad_feats = torch.zeros_like(feats) if ctx.needs_input_grad[0] else None
        grad_w = torch.zeros_like(w) if ctx.needs_input_grad[1] else None
        for k, (o_rows, i_rows) in enumerate(ctx.pairs):
            if not len(o_rows):
                continue
            g = grad_out[o_rows]
            if grad_feats is not None:
                grad_feats.index_add_(0, i_rows, g @ w[k].t())
            if grad_w is not None:
                grad_w[k] = feats[i_rows].t() @ g
        return grad_feats, grad_w, None, None


class SubMConv3d(_SparseConvBase):
    """Submanifold convolution: odd kernel, stride 1; output only at the input's active sites."""

    def __init__(self, cin: int, cout: int, kernel: int = 3, bias: bool = True) -> None:
        super().__init__(cin, cout, kernel, bias)
        if any(k % 2 == 0 for k in self.kernel):
            raise ValueError("a submanifold kernel must be odd")
        self.pad = tuple(k // 2 for k in self.kernel)

    def forward(self, x: SparseTensor) -> SparseTensor:
        if x.backend == "spconv":
            return x.replace(spconv_backend.conv(self, x, subm=True)[1])
        key = ("subm", self.kernel)
        if key not in x.maps:
            x.maps[key] = self._kernel_map(x, x.coords - torch.tensor([0, *self.pad], device=x.coords.device))
        return x.replace(self._gather_scatter(x, len(x.coords), x.maps[key]))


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
        spatial = self.out_spatial(x.spatial)
        if x.backend == "spconv":
            coords, feats = spconv_backend.conv(self, x, subm=False)
            return SparseTensor(coords, feats, spatial, x.batch_size, backend="spconv")
        key = ("conv", self.kernel, self.stride, self.padding)
        if key not in x.maps:
            x.maps[key] = self._output_map(x, spatial)
        out_coords, pairs = x.maps[key]
        return SparseTensor(out_coords, self._gather_scatter(x, len(out_coords), pairs), spatial, x.batch_size,
                            backend=x.backend)

    def _output_map(self, x: SparseTensor, spatial: tuple[int, int, int]) -> tuple[torch.Tensor, list]:
        """Output sites (every site whose receptive field holds an active input, in (batch, x, y, z)
        order) and the map."""
        dev = x.coords.device
        stride = torch.tensor(self.stride, device=dev)
        pad = torch.tensor(self.padding, device=dev)
        bound = torch.tensor(spatial, device=dev)
        p, b = x.coords[:, 1:], x.coords[:, 0]
        keys = []
        if self.kernel == self.stride and self.padding == (0, 0, 0):  # each input feeds exactly one output
            q = torch.div(p, stride, rounding_mode="floor")
            inb = (q < bound).all(1)
            keys.append(hash_coords(torch.cat([b[inb, None], q[inb]], 1), spatial))
        else:
            for o in self.offsets:  # q = (p + pad - o) / stride where that is a whole site inside the output
                num = p + pad - torch.tensor(o, device=dev)
                ok = ((num % stride) == 0).all(1)
                q = torch.div(num[ok], stride, rounding_mode="floor")
                inb = ((q >= 0) & (q < bound)).all(1)
                keys.append(hash_coords(torch.cat([b[ok][inb, None], q[inb]], 1), spatial))
        out_keys = torch.unique(torch.cat(keys))  # sorted: the keys order sites as (batch, x, y, z)
        X, Y, Z = spatial
        out_coords = torch.stack([out_keys // (X * Y * Z), out_keys // (Y * Z) % X, out_keys // Z % Y, out_keys % Z], 1)
        corner = torch.cat([out_coords[:, :1], out_coords[:, 1:] * stride - pad], 1)
        return out_coords, self._kernel_map(x, corner)


class SparseBatchNorm(nn.BatchNorm1d):
    """BatchNorm over the active sites' features."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        return x.replace(super().forward(x.feats))


class SparseReLU(nn.Module):
    def forward(self, x: SparseTensor) -> SparseTensor:
        return x.replace(torch.relu(x.feats))
