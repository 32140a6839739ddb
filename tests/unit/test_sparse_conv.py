"""The sparse convolutions equal dense conv3d at the active sites, forward and backward, to 1e-4:
the pure-PyTorch backend on CPU (and on CUDA), and spconv on CUDA, where it trains. (spconv's
CPU build has no backward; its CPU forward is checked in test_spconv_backend.py.)"""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from sparse_inputs import no_tf32, random_sparse

from vln3d.models import spconv_backend
from vln3d.models.sparse_conv import SparseConv3d, SparseTensor, SubMConv3d

NO_CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
NO_SPCONV = pytest.mark.skipif(not spconv_backend.available(), reason="needs spconv installed")
SETTINGS = [
    pytest.param(("torch", "cpu", torch.float64), id="torch-cpu"),
    pytest.param(("torch", "cuda", torch.float32), id="torch-cuda", marks=NO_CUDA),
    pytest.param(("spconv", "cuda", torch.float32), id="spconv-cuda", marks=[NO_CUDA, NO_SPCONV]),
]


@pytest.fixture(params=SETTINGS)
def setting(request):
    """(backend, device, dtype); float32 on CUDA with TF32 off, so 1e-4 is a fair bound."""
    with no_tf32():
        yield request.param


def dense_input(x: SparseTensor) -> torch.Tensor:
    return x.dense().detach().requires_grad_(True)


@pytest.mark.parametrize("kernel", [1, 3, (3, 1, 3)])
def test_submanifold_equals_dense(kernel, setting):
    x = random_sparse(0, setting=setting)
    conv = SubMConv3d(5, 4, kernel).to(x.feats.device, x.feats.dtype)
    y = conv(x)
    d = dense_input(x)
    pad = tuple(k // 2 for k in conv.kernel)
    ref = F.conv3d(d, conv.weight, conv.bias, padding=pad)
    c = x.coords
    ref_active = ref[c[:, 0], :, c[:, 1], c[:, 2], c[:, 3]]
    torch.testing.assert_close(y.feats, ref_active, atol=1e-4, rtol=1e-4)
    r = torch.randn_like(y.feats)
    (y.feats * r).sum().backward()
    gw, gb, gx = conv.weight.grad.clone(), conv.bias.grad.clone(), x.feats.grad.clone()
    conv.zero_grad()
    (ref_active * r).sum().backward()
    torch.testing.assert_close(gw, conv.weight.grad, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(gb, conv.bias.grad, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(gx, d.grad[c[:, 0], :, c[:, 1], c[:, 2], c[:, 3]], atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("kernel, stride, padding", [(2, 2, 0), (3, 2, 1), ((3, 3, 2), (2, 2, 1), (1, 1, 0))])
def test_strided_equals_dense(kernel, stride, padding, setting):
    x = random_sparse(1, setting=setting)
    conv = SparseConv3d(5, 3, kernel, stride, padding).to(x.feats.device, x.feats.dtype)
    y = conv(x)
    d = dense_input(x)
    ref = F.conv3d(d, conv.weight, conv.bias, stride=stride, padding=padding)
    assert tuple(ref.shape[2:]) == y.spatial
    # active output sites = those whose receptive field holds an active input
    occ = F.conv3d(_occupancy(x), torch.ones(1, 1, *conv.kernel, dtype=x.feats.dtype, device=x.feats.device),
                   stride=stride, padding=padding)
    expect = (occ[:, 0] > 0).nonzero()
    assert torch.equal(torch.unique(y.coords, dim=0), torch.unique(expect, dim=0))
    c = y.coords
    ref_active = ref[c[:, 0], :, c[:, 1], c[:, 2], c[:, 3]]
    torch.testing.assert_close(y.feats, ref_active, atol=1e-4, rtol=1e-4)
    r = torch.randn_like(y.feats)
    (y.feats * r).sum().backward()
    gw, gx = conv.weight.grad.clone(), x.feats.grad.clone()
    conv.zero_grad()
    (ref_active * r).sum().backward()
    torch.testing.assert_close(gw, conv.weight.grad, atol=1e-4, rtol=1e-4)
    xc = x.coords
    torch.testing.assert_close(gx, d.grad[xc[:, 0], :, xc[:, 1], xc[:, 2], xc[:, 3]], atol=1e-4, rtol=1e-4)


def _occupancy(x: SparseTensor) -> torch.Tensor:
    occ = torch.zeros((x.batch_size, 1, *x.spatial), dtype=x.feats.dtype, device=x.feats.device)
    c = x.coords
    occ[c[:, 0], 0, c[:, 1], c[:, 2], c[:, 3]] = 1
    return occ


def test_float32_and_empty_inputs():
    x = random_sparse(2)
    x32 = SparseTensor(x.coords, x.feats.detach().float(), x.spatial, x.batch_size)
    conv = SubMConv3d(5, 6)
    assert conv(x32).feats.dtype == torch.float32
    empty = SparseTensor(x.coords[:0], x32.feats[:0], x.spatial, 2)
    assert conv(empty).feats.shape == (0, 6)
    assert SparseConv3d(5, 6)(empty).feats.shape == (0, 6)


def test_empty_inputs_on_every_backend(setting):
    x = random_sparse(3, setting=setting)
    empty = SparseTensor(x.coords[:0], x.feats[:0], x.spatial, 2, backend=x.backend)
    for conv in (SubMConv3d(5, 6), SparseConv3d(5, 6)):
        out = conv.to(x.feats.device, x.feats.dtype)(empty)
        assert out.feats.shape == (0, 6) and out.coords.shape == (0, 4) and out.backend == x.backend


def test_large_grids_use_a_sorted_search_with_the_same_maps(monkeypatch):
    """Grids over DENSE_INDEX_CELLS look sites up by sorted-key search instead of a dense table:
    the same kernel maps, so the same outputs bit for bit."""
    from vln3d.models import sparse_conv

    def outputs():
        torch.manual_seed(0)
        x = random_sparse(4)
        convs = [SubMConv3d(5, 4, 3).double(), SparseConv3d(5, 4, 3, 2, 1).double(), SparseConv3d(5, 4, 2, 2).double()]
        return [(y.coords, y.feats) for y in (c(x) for c in convs)]

    table = outputs()
    monkeypatch.setattr(sparse_conv, "DENSE_INDEX_CELLS", 0)
    for (c1, f1), (c2, f2) in zip(table, outputs(), strict=True):
        assert torch.equal(c1, c2) and torch.equal(f1, f2)
