"""Backend choice and the spconv adapter: selection and refusals (no spconv needed), and spconv's
CPU forward with one thread, the one CPU setting where it is correct, against the pure-PyTorch
layers (same weights, same sites). The GPU forward and backward are in test_sparse_conv.py."""

from __future__ import annotations

import pytest
import torch
from sparse_inputs import no_tf32, random_counts, random_sparse

from vln3d.devices import resolve_device, torch_threads
from vln3d.errors import ConfigError
from vln3d.models import spconv_backend
from vln3d.models.encoder import EncoderConfig, SemanticEncoder
from vln3d.models.sparse_conv import SparseConv3d, SparseTensor, SubMConv3d
from vln3d.models.spconv_backend import SpconvUnsafeError, resolve_backend

needs_spconv = pytest.mark.skipif(not spconv_backend.available(), reason="needs spconv installed")


@pytest.mark.parametrize("installed", [True, False])
def test_auto_picks_spconv_only_on_cuda_where_installed(monkeypatch, installed):
    monkeypatch.setattr(spconv_backend, "available", lambda: installed)
    assert resolve_backend("auto", "cpu") == "torch"
    assert resolve_backend("torch", "cuda") == "torch"
    assert resolve_backend("auto", "cuda") == ("spconv" if installed else "torch")


def test_refusals_name_the_key_and_the_reason(monkeypatch):
    with pytest.raises(ConfigError, match=r"encode\.backend: unknown backend 'cudnn'"):
        resolve_backend("cudnn", "cpu", "encode.backend")
    monkeypatch.setattr(spconv_backend, "available", lambda: False)
    with pytest.raises(ConfigError, match=r"pretrain\.backend: 'spconv' is not installed.*spconv-cu"):
        resolve_backend("spconv", "cuda", "pretrain.backend")
    monkeypatch.setattr(spconv_backend, "available", lambda: True)
    with pytest.raises(ConfigError, match=r"pretrain\.backend: .*no backward"):
        resolve_backend("spconv", "cpu", "pretrain.backend", training=True)
    with pytest.raises(ConfigError, match=r"more than one torch thread \(2 now\)"):
        resolve_backend("spconv", "cpu", "encode.backend", threads=2)
    assert resolve_backend("spconv", "cpu", threads=1) == "spconv"
    assert resolve_backend("spconv", "cuda", training=True, threads=8) == "spconv"


def test_device_names_are_checked():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ConfigError, match=r"pretrain\.device: 'gpu' is not a device"):
        resolve_device("gpu", "pretrain.device")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match=r"encode\.device: 'cuda' but CUDA is not available"):
            resolve_device("cuda", "encode.device")


def test_a_tensor_names_a_known_backend():
    with pytest.raises(ValueError, match="backend 'fast'"):
        SparseTensor(torch.zeros((0, 4), dtype=torch.long), torch.zeros((0, 3)), (4, 4, 4), 1, backend="fast")


def _sparse(seed: int, backend: str) -> SparseTensor:
    return random_sparse(seed, (12, 11, 9), 3, 6, 0.2, (backend, "cpu", torch.float64))


def _by_site(x: SparseTensor) -> tuple[torch.Tensor, torch.Tensor]:
    order = torch.argsort(x.keys())
    return x.coords[order], x.feats[order]


@needs_spconv
@pytest.mark.parametrize("make", [lambda: SubMConv3d(6, 5, 3), lambda: SubMConv3d(6, 5, (3, 1, 3)),
                                  lambda: SubMConv3d(6, 5, 1), lambda: SubMConv3d(6, 5, 1, bias=False),
                                  lambda: SparseConv3d(6, 5, 1, 1), lambda: SparseConv3d(6, 5, 1, 2),
                                  lambda: SparseConv3d(6, 5, 2, 2), lambda: SparseConv3d(6, 5, 3, 2, 1),
                                  lambda: SparseConv3d(6, 5, (2, 2, 1), (2, 2, 1))])
def test_cpu_forward_with_one_thread_equals_torch(make):
    torch.manual_seed(0)
    conv = make().double()
    with torch.inference_mode(), torch_threads(1):
        ref = conv(_sparse(0, "torch"))
        out = conv(_sparse(0, "spconv"))
    assert out.backend == "spconv" and out.spatial == ref.spatial
    if isinstance(conv, SubMConv3d):  # same sites in the same order
        assert torch.equal(out.coords, ref.coords)
        torch.testing.assert_close(out.feats, ref.feats, atol=1e-10, rtol=1e-10)
    else:  # same set of output sites, whatever the order
        (rc, rf), (oc, of) = _by_site(ref), _by_site(out)
        assert torch.equal(rc, oc)
        torch.testing.assert_close(of, rf, atol=1e-10, rtol=1e-10)


@needs_spconv
def test_cpu_encoder_forward_equals_torch_and_the_unsafe_cases_are_refused():
    """Every stage's output and F_sem, relative to their scale. BatchNorm normalises with batch
    statistics (training mode, no gradients), so no stage's signal fades under the head's bias: an
    F_sem compared after it had faded would hide a wrong layer (it once hid spconv's 1x1 path)."""
    torch.manual_seed(0)
    enc = SemanticEncoder(EncoderConfig(widths=(8, 8, 8), grid=(32, 32, 8), out_channels=16))
    coords, feats = random_counts(1)

    def outputs() -> list[torch.Tensor]:
        with torch.no_grad(), torch_threads(1):
            return [*(enc.features(coords, feats, 2, keep=i)[1] for i in range(3)), enc(coords, feats, 2)]

    ref = outputs()
    assert enc.use_backend("spconv", threads=1) == "spconv"
    for r, o in zip(ref, outputs(), strict=True):
        spread = float(r.std())
        assert spread > 0.1
        torch.testing.assert_close(o, r, atol=1e-4 * spread, rtol=1e-4)
    with torch.inference_mode(), torch_threads(2), pytest.raises(SpconvUnsafeError, match="more than one torch thread"):
        enc(coords, feats, 2)
    with torch_threads(1), pytest.raises(SpconvUnsafeError, match="no backward"):
        enc(coords, feats, 2)  # grad mode: the encoder's weights need gradients
    assert "_spconv_impl" not in str(list(enc.state_dict()))  # checkpoints do not depend on the backend


@needs_spconv
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_encoder_training_step_equals_torch():
    """The whole encoder trained one step on CUDA: spconv gives torch's output and gradients."""
    torch.manual_seed(0)
    enc = SemanticEncoder(EncoderConfig(widths=(8, 16, 16), grid=(32, 32, 8), out_channels=16)).cuda()
    coords, feats = (t.cuda() for t in random_counts(1))
    results = []
    with no_tf32():
        for backend in ("torch", "spconv"):
            assert enc.use_backend(backend, training=True) == backend
            enc.zero_grad()
            out = enc(coords, feats, 2)
            out.square().mean().backward()
            results.append((out.detach(), {k: p.grad.clone() for k, p in enc.named_parameters()}))
    (o1, g1), (o2, g2) = results
    torch.testing.assert_close(o2, o1, atol=1e-4, rtol=1e-4)
    for k in g1:
        torch.testing.assert_close(g2[k], g1[k], atol=1e-4, rtol=1e-3, msg=k)
    assert enc.use_backend("auto", training=True) == "spconv"



@pytest.mark.parametrize("stage", ["pretrain", "encode"])
def test_a_bad_backend_in_a_config_is_refused_when_it_is_read(stage):
    """The config layer checks the value before anything runs, naming the file and the key."""
    import importlib

    from vln3d.config import build

    params = importlib.import_module(f"vln3d.stages.{stage}").Params
    assert build(params, {"backend": "spconv"}, f"x.yaml: {stage}").backend == "spconv"
    with pytest.raises(ConfigError, match=rf"x\.yaml: {stage}\.backend: must be one of \['auto', 'torch', 'spconv'\]"):
        build(params, {"backend": "cudnn"}, f"x.yaml: {stage}")
