"""Random sparse inputs for the convolution and encoder tests, and float32 without TF32."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from vln3d.models.sparse_conv import SparseTensor


def random_sparse(seed: int, spatial=(9, 8, 7), batch=2, cin=5, density=0.25,
                  setting=("torch", "cpu", torch.float64)) -> SparseTensor:
    """Active sites with probability ``density``, unit-normal features (requiring gradients);
    ``setting`` is (backend, device, dtype)."""
    backend, device, dtype = setting
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand((batch, *spatial), generator=g) < density
    coords = mask.nonzero()
    feats = torch.randn((len(coords), cin), generator=g, dtype=torch.float64)
    return SparseTensor(coords.to(device), feats.to(device, dtype).requires_grad_(True), spatial, batch,
                        backend=backend)


def random_counts(seed: int, batch=2, grid=(32, 32, 8), density=0.1) -> tuple[torch.Tensor, torch.Tensor]:
    """An encoder's input: (K, 4) coordinates and (K, 150) class counts 0-2."""
    g = torch.Generator().manual_seed(seed)
    coords = (torch.rand((batch, *grid), generator=g) < density).nonzero()
    return coords, torch.randint(0, 3, (len(coords), 150), generator=g).float()


@contextlib.contextmanager
def no_tf32() -> Iterator[None]:
    """float32 on CUDA without TF32 (so 1e-4 is a fair bound), restored after."""
    saved = torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
    try:
        yield
    finally:
        torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32 = saved
